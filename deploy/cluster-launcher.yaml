# Ray cluster launcher config for machines you already have (on-prem, `provider: local`):
#
#   ray up deploy/cluster-launcher.yaml          # starts head + workers over SSH, in Docker
#   ray dashboard deploy/cluster-launcher.yaml   # SSH tunnel: the head's dashboard on 127.0.0.1:8265
#   RAY_AUTH_MODE=token ray job submit --address http://127.0.0.1:8265 \
#     --runtime-env deploy/runtime_env.yaml -- python jobs/active_loop.py --config configs/cluster.yaml
#   ray down deploy/cluster-launcher.yaml
#
# Every address below is a PLACEHOLDER (TEST-NET-2 documentation range): put your hosts in.
# Every host mounts the shared volume at /mnt/activelo (NFS), so storage.root of
# configs/cluster.yaml (/mnt/activelo/runs) is the same folder everywhere.
# Token auth: the token file ~/.ray/auth_token of the machine running `ray up` (create it with
# `ray get-auth-token --generate`) is copied to every node; RAY_AUTH_MODE=token on each `ray start`.
# Cloud instead: replace `provider` with e.g. {type: aws, region: eu-central-1} and add
# available_node_types (head m6i.2xlarge, workers g5.2xlarge) as in Ray's example-full.yaml.
cluster_name: activelo

provider:
  type: local
  head_ip: 198.51.100.10                        # PLACEHOLDER: head host
  worker_ips: [198.51.100.11, 198.51.100.12]    # PLACEHOLDER: GPU worker hosts

auth:
  ssh_user: ubuntu                               # PLACEHOLDER
  ssh_private_key: ~/.ssh/id_ed25519             # a path on your machine, never the key itself

min_workers: 2
max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  image: registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0   # built from deploy/Dockerfile
  container_name: activelo
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536
    - --shm-size=8g
    - -v /mnt/activelo:/mnt/activelo
    # Tracking server (not a secret). Credentials: an env file kept on each host by your secret
    # store, e.g. MLFLOW_TRACKING_USERNAME/MLFLOW_TRACKING_PASSWORD lines, mode 0600.
    - -e ACTIVELO_MLFLOW_URI=http://mlflow.internal.example:5000            # PLACEHOLDER
    - --env-file /etc/activelo/mlflow.env
  worker_run_options:
    - --gpus all

file_mounts:
  # the Ray token, from the file on your machine to the same path on every node
  "~/.ray/auth_token": "~/.ray/auth_token"

initialization_commands: []
setup_commands: []
head_setup_commands: []
worker_setup_commands: []

head_start_ray_commands:
  - ray stop
  # dashboard on the head's loopback only: reach it with `ray dashboard` (SSH tunnel)
  - >-
    ulimit -n 65536; RAY_AUTH_MODE=token ray start --head --port=6379 --num-cpus=0
    --dashboard-host=127.0.0.1 --dashboard-port=8265
    --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; RAY_AUTH_MODE=token ray start --address=$RAY_HEAD_IP:6379
