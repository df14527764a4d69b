import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KITTI_ROOT = Path(os.environ.get("ACTIVELO_KITTI_ROOT", REPO.parent / "shared" / "data" / "kitti"))

os.environ.setdefault("OMP_NUM_THREADS", "1")
# Local test clusters stay on the loopback (see activelo_dist/pipeline/ray_utils.py).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    if not (KITTI_ROOT / "poses").is_dir():
        pytest.skip(f"real KITTI slice not found at {KITTI_ROOT} (set ACTIVELO_KITTI_ROOT or place ../shared/data/kitti)")
    return KITTI_ROOT


@pytest.fixture(scope="session")
def ray_local():
    """One local Ray cluster for the whole session: 2 CPUs, loopback only."""
    import ray

    from activelo_dist.config import RayConfig
    from activelo_dist.pipeline.ray_utils import init_ray

    if not ray.is_initialized():
        init_ray(RayConfig(num_cpus=2))
    yield ray
    ray.shutdown()


@pytest.fixture(autouse=True)
def _no_leaked_mlflow_uri(monkeypatch):
    """mlflow.set_tracking_uri() exports MLFLOW_TRACKING_URI into os.environ; without this, a test
    that logged to its own store would send the next test's subprocesses (which inherit the
    environment) to that store. Each test starts without it and leaves none behind."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("ACTIVELO_MLFLOW_URI", raising=False)
