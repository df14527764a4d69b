import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KITTI_ROOT = Path(os.environ.get("ACTIVELO_KITTI_ROOT", REPO.parent / "shared" / "data" / "kitti"))
WADS_ROOT = Path(os.environ.get("ACTIVELO_WADS_ROOT", REPO.parent / "shared" / "data" / "wads"))

os.environ.setdefault("OMP_NUM_THREADS", "1")
# Local test clusters stay on the loopback (see activelo_dist/pipeline/ray_utils.py).
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    if not (KITTI_ROOT / "poses").is_dir():
        pytest.skip(f"real KITTI slice not found at {KITTI_ROOT} (set ACTIVELO_KITTI_ROOT or place ../shared/data/kitti)")
    return KITTI_ROOT


@pytest.fixture(scope="session")
def wads_root() -> Path:
    if not (WADS_ROOT / "sequences" / "36" / "velodyne").is_dir():
        pytest.skip(f"real WADS scans not found at {WADS_ROOT} (set ACTIVELO_WADS_ROOT or place ../shared/data/wads)")
    return WADS_ROOT


@pytest.fixture(scope="session")
def tiny_pool(tmp_path_factory) -> Path:
    """The synthetic `tiny` pool (no KITTI needed), generated once per session; tests read it and
    copy it before changing anything (``tests/test_hardening.py:copy_pool``)."""
    from activelo_dist.pipeline.synth_job import generate_pool

    out = tmp_path_factory.mktemp("tiny_pool")
    return Path(generate_pool("tiny", out, seed=0, workers=1, in_process=True))


@pytest.fixture
def ray_local():
    """A local Ray cluster (2 CPUs, loopback only), shared by the tests while it is up.

    Started on first use and kept; started again when something in between shut it down (an
    in-process CLI command stops Ray on exit so that its log threads do not write to the restored
    terminal). Shut down at the end of the session (``_ray_session_shutdown``).
    """
    import ray

    from activelo_dist.config import RayConfig
    from activelo_dist.pipeline.ray_utils import init_ray

    if not ray.is_initialized():
        init_ray(RayConfig(num_cpus=2))
    yield ray


@pytest.fixture(scope="session", autouse=True)
def _ray_session_shutdown():
    yield
    import sys

    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


@pytest.fixture(autouse=True)
def _no_leaked_mlflow_uri(monkeypatch):
    """mlflow.set_tracking_uri() exports MLFLOW_TRACKING_URI into os.environ; without this, a test
    that logged to its own store would send the next test's subprocesses (which inherit the
    environment) to that store. Each test starts without it and leaves none behind."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.delenv("ACTIVELO_MLFLOW_URI", raising=False)
