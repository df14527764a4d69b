# Runtime environment for `ray job submit` from a checkout of this repo:
#   ray job submit --address http://127.0.0.1:8265 --runtime-env deploy/runtime_env.yaml \
#     -- python jobs/active_loop.py --config configs/cluster.yaml
# (same as --runtime-env-json '{"working_dir": ".", "excludes": [...]}').
# The working dir is uploaded to the cluster (limit 500 MiB): leave out run outputs, MLflow
# stores, parquet tables, caches and git history. Data lives on storage.root, never in the upload.
working_dir: "."
excludes:
  - "runs/"
  - "mlruns/"
  - "mlflow.db"
  - "*.parquet"
  - "*.bin"
  - ".git/"
  - "**/__pycache__/"
  - ".pytest_cache/"
  - ".ruff_cache/"
  - "*.egg-info/"
  - ".benchmarks/"
