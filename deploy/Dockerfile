# Image for the Ray head and workers (KubeRay manifests and the cluster launcher use it).
# Ray comes from the base image AND the pin in pyproject.toml: both 2.60.0 (tests/test_deploy.py
# checks they agree). The package is installed exactly as the README and .ci/run do it:
# `bash scripts/install.sh`.
#
#   docker build -f deploy/Dockerfile -t registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0 .
#   docker push registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0
#
# GPU nodes: the PyPI torch wheel bundles its CUDA runtime, so the same image serves the
# `gpu` worker group (or build FROM rayproject/ray:2.60.0-py311-gpu). For a CPU-only image pass
#   --build-arg ACTIVELO_TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG RAY_IMAGE=rayproject/ray:2.60.0-py311
FROM ${RAY_IMAGE}

ARG ACTIVELO_TORCH_INDEX=""
ENV ACTIVELO_TORCH_INDEX=${ACTIVELO_TORCH_INDEX} \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    OMP_NUM_THREADS=1

# deploy/Dockerfile.dockerignore keeps runs/, mlruns/, parquet files and .git out of the context.
WORKDIR /home/ray/activelo-dist
COPY --chown=ray:users . /home/ray/activelo-dist
# The README's install: system libs (libusb for open3d, via sudo in the ray image), torch, then
# `pip install -e ".[dev]"` (pins ray[data,train,default]==2.60.0 and torch==2.13.0).
RUN bash scripts/install.sh \
 && python -c "import ray; assert ray.__version__ == '2.60.0', ray.__version__"
# Jobs run from the WORKDIR: `python jobs/active_loop.py --config configs/cluster.yaml`.
