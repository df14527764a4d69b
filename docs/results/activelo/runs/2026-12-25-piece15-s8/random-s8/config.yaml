storage:
  root: /work/p15s8
  mlflow_uri: ''
data:
  point_columns: 4
  lidar_rate_hz: 10.0
  catalog: /work/pools/benchmark/catalog_noopen.parquet
  kitti_poses: auto
  synth_preset: benchmark
  synth_seed: 0
  strict: false
preprocessing:
  min_range_m: 1.0
  max_range_m: 60.0
  remove_ground: false
  ground_height_m: -1.5
  voxel_size_m: 0.3
  normal_radius_m: 1.0
  normal_max_nn: 30
  n_points: 512
  seed: 0
  dense_max_points: 32768
  cache: true
model:
  levels: 2
  feature_dim: 16
  knn: 8
  corr_knn: 8
  level_ratio: 0.5
  min_level_points: 32
  coarse_layers: 2
  edge_levels: 1
  refine_steps: 0
  coarse_steps: 0
  dense_iterations: 8
  dense_max_corr_m: 1.0
  dense_tol_m: 0.0001
  dense_tol_rad: 1.0e-05
  damping: 1.0e-06
  solver_iterations: 1
  normal_knn: 12
  sigma_coarse_m: 2.0
  sigma_fine_m: 0.5
  init: constant_velocity
  inference: frame_to_frame
  local_map:
    voxel_size_m: 1.0
    max_points_per_voxel: 20
    max_distance_m: 60.0
    max_range_m: 0.0
    source_points: 0
    initial_threshold_m: 2.0
    min_motion_m: 0.1
    gate_min_m: 0.3
    gate_max_m: 0.0
    coarse: first
    dense_iterations: 0
    robust_kernel: 0.0
    search: incremental
    rebuild_fraction: 0.25
    normals: kept
train:
  supervised_weight: 0.0
  huber_delta_m: 0.05
  max_corr_dist_m: 2.0
  level_decay: 0.5
  planarity_weighted: true
  loss_source_points: 2048
  source_planarity_weighted: true
  redescend_scale_m: 0.0
  num_workers: 1
  cpus_per_worker: 1.0
  use_gpu: false
  batch_size: 8
  lr: 0.001
  lr_after: 0.0001
  lr_drop_epoch: 15
  betas:
  - 0.9
  - 0.99
  pair_stride: 1
  max_pairs_per_sequence: 0
  aug_yaw_deg: 5.0
  aug_translation_m: 0.3
  init_perturb_prob: 0.5
  init_perturb_m: 0.1
  init_perturb_deg: 0.5
  max_failures: 2
  checkpoints_to_keep: 2
  memory_cache_mb: 1024
  seed: 0
itss:
  resample_step_m: 1.0
  window_m: 20.0
  turn_threshold_deg: 30.0
  nms_radius_m: 20.0
  stop_gate_m: 0.2
  outlier_eps_m: 0.3
  frame_stride: 1
  max_scan_pairs: 0
  trajectory_source: auto
  u: 6
  domain: general
  lambdas:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  n_intervals: 2
  interval_kind: equal_count
  normalisation: robust
  budget_kind: sequences
  budget: 0.0
  time_limit_s: 30.0
  mip_rel_gap: 0.0001
  features_cache: ''
ais:
  srl_max_residual_m: 0.5
  aug_scale: 0.5
  pil_normalise: augmentation
  pil_dense: false
  n_augmentations: 3
  h: 5
  srl_weight: 1.0
  pil_weight: 1.0
  pil_floor: 0.001
  pair_stride: 1
  max_pairs_per_sequence: 3
  num_actors: 2
  cpus_per_actor: 0.9
  batch_size: 16
strategy:
  names:
  - random
  - activelo
  seeds:
  - 8
  rounds: 6
  epochs_init: 8
  epochs_round: 2
  epochs_full: 10
  eval_every: 1
  eval_budgets_pct:
  - 10.0
  - 26.0
  - 43.0
  - 59.0
  lr_drop_after_init: true
  lr_settle_epochs: 0
  share_training: true
evaluation:
  split: test
  segment_lengths_m:
  - 100.0
  - 200.0
  - 300.0
  - 400.0
  - 500.0
  - 600.0
  - 700.0
  - 800.0
  step_frames: 10
  plots: true
  parallel: auto
  ray_min_sequences: 4
  cpus_per_sequence: 1.0
  batch_size: 8
  lockstep_sequences: 16
baselines:
  methods: []
  min_range_m: 0.0
  max_range_m: 0.0
  icp_voxel_m: 0.3
  icp_max_correspondence_m: 1.0
  icp_normal_radius_m: 1.0
  icp_normal_max_nn: 30
  icp_max_iterations: 100
  vgicp_downsampling_m: 0.25
  vgicp_voxel_resolution_m: 1.0
  vgicp_max_correspondence_m: 1.0
  vgicp_num_neighbors: 20
  vgicp_max_iterations: 20
  kiss_max_range_m: 100.0
  kiss_min_range_m: 0.0
  kiss_voxel_size_m: 0.0
  kiss_correct_kitti_scan: false
tracking:
  experiment: benchmark
  enabled: true
ray:
  address: ''
  num_cpus: 2
compare:
  metric: t_rel
  alpha: 0.05
  primary:
    a: activelo
    b: random
    budgets:
    - 23
    - 38
    - 52
    budget_b: null
  secondary:
  - a: activelo
    b: random
    budgets:
    - 23
    budget_b: null
  - a: activelo
    b: random
    budgets:
    - 38
    budget_b: null
  - a: activelo
    b: random
    budgets:
    - 52
    budget_b: null
  - a: activelo
    b: srl
    budgets:
    - 23
    - 38
    - 52
    budget_b: null
  - a: activelo
    b: pil
    budgets:
    - 23
    - 38
    - 52
    budget_b: null
  - a: oracle
    b: random
    budgets:
    - 23
    - 38
    - 52
    budget_b: null
  - a: activelo
    b: random_init
    budgets:
    - 9
    budget_b: null
  equivalence:
    a: activelo
    b: full
    budgets:
    - 52
    budget_b: 100
  equivalence_margin: 0.2
