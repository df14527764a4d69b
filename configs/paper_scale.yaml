# The paper's sizes for a GPU cluster: 8192 points per scan, a 4-level pyramid, the paper's
# schedule, DDP over GPU workers. Use with configs/cluster.yaml for storage and the cluster.
storage:
  root: runs/paper_scale
data:
  synth_preset: benchmark
preprocessing:
  n_points: 8192
  voxel_size_m: 0.1
model:
  levels: 4
  feature_dim: 64
  knn: 16
  corr_knn: 16
  edge_levels: 2
  refine_steps: 1
train:
  num_workers: 4
  use_gpu: true
  batch_size: 8
ais:
  h: 5
  num_actors: 4
  n_augmentations: 8
itss:
  u: 6
strategy:
  names: [activelo, srl, pil, random, full]
  seeds: [0, 1, 2]
  rounds: 7
  epochs_init: 15
  epochs_round: 5
  epochs_full: 50
ray:
  num_cpus: 16
tracking:
  experiment: paper_scale
