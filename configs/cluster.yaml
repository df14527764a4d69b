# The active loop on a Ray cluster (KubeRay RayJob in deploy/rayjob.yaml, or `ray up
# deploy/cluster-launcher.yaml` + `ray job submit`): shared storage, join the running cluster,
# the `benchmark` pool at cluster sizes (GPU DDP training, more scoring actors, denser scans).
# The MLflow server comes from ACTIVELO_MLFLOW_URI (deploy/k8s-common.yaml's ConfigMap); with
# it unset, runs go to sqlite under storage.root. No credentials here: they come from Secrets.
storage:
  root: /mnt/activelo/runs          # the shared PVC / NFS mount; or s3://<bucket>/activelo/runs
data:
  synth_preset: benchmark
  kitti_poses: /mnt/activelo/kitti/poses   # KITTI odometry poses 00-10 copied onto the shared volume
preprocessing:
  n_points: 4096
  voxel_size_m: 0.2
model:
  levels: 4
  feature_dim: 64
train:
  num_workers: 2                    # one per GPU of the `gpu` worker group
  use_gpu: true
  cpus_per_worker: 4
  batch_size: 8
itss:
  u: 6
ais:
  h: 5
  num_actors: 4
  n_augmentations: 8
  batch_size: 8
strategy:
  names: [activelo, srl, pil, random, full]
  seeds: [0, 1, 2]
  rounds: 6
  epochs_init: 15
  epochs_round: 5
  epochs_full: 50
tracking:
  experiment: cluster
ray:
  address: auto                     # join the cluster this job was submitted to
