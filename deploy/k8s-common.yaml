# Shared pieces for deploy/raycluster.yaml and deploy/rayjob.yaml: apply once per namespace.
#
#   kubectl apply -f deploy/k8s-common.yaml
#
# Secrets are NOT in this file (no credentials in the repo). Create them from your shell:
#
#   # Ray token auth (required): one token shared by every Ray container and the submitter.
#   ray get-auth-token --generate             # writes ~/.ray/auth_token if absent
#   kubectl create secret generic activelo-ray-token --from-file=auth_token="$HOME/.ray/auth_token"
#
#   # MLflow server credentials (only if your tracking server needs them):
#   kubectl create secret generic activelo-mlflow-credentials \
#     --from-literal=MLFLOW_TRACKING_USERNAME=... --from-literal=MLFLOW_TRACKING_PASSWORD=...
#   #   (or --from-literal=MLFLOW_TRACKING_TOKEN=...)
#
#   # s3:// storage.root only (prefer IRSA / Pod Identity / Workload Identity instead of keys):
#   kubectl create secret generic activelo-s3-credentials \
#     --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=...
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: activelo-env
  labels:
    app.kubernetes.io/part-of: activelo
data:
  # MLflow tracking server reachable from the pods (a ClusterIP service, never a public address).
  ACTIVELO_MLFLOW_URI: "http://mlflow.mlflow.svc.cluster.local:5000"   # PLACEHOLDER: your server
  OMP_NUM_THREADS: "1"
  RAY_USAGE_STATS_ENABLED: "0"
  # s3:// storage.root: region/endpoint for pyarrow.fs (uncomment as needed)
  # AWS_DEFAULT_REGION: "eu-central-1"
  # AWS_ENDPOINT_URL: "http://minio.minio.svc.cluster.local:9000"
---
# Shared storage for pool, features, scores, run state, checkpoints (storage.root =
# /mnt/activelo/runs in configs/cluster.yaml). Needs ReadWriteMany: NFS, CephFS, EFS, Filestore…
# Alternative: no PVC, storage.root: s3://<bucket>/activelo/runs (pyarrow.fs) with the
# activelo-s3-credentials Secret or a cloud workload identity.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: activelo-shared
  labels:
    app.kubernetes.io/part-of: activelo
spec:
  accessModes: ["ReadWriteMany"]
  storageClassName: nfs-client          # PLACEHOLDER: an RWX storage class of your cluster
  resources:
    requests:
      storage: 500Gi
