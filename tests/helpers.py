"""Small fakes and builders shared by tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from activelo_dist.core.se3 import euler_to_rotation, make_se3
from activelo_dist.data.kitti import write_scan, write_sequence_meta


def straight_trajectory(n: int, step: float = 1.0) -> np.ndarray:
    """``[n, 4, 4]`` poses moving along +x."""
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * step
    return T


def box_scene_points(n: int = 4000, seed: int = 0) -> np.ndarray:
    """Points on a floor and three walls around the origin: well-constrained for registration."""
    rng = np.random.default_rng(seed)
    k = n // 4
    floor = np.c_[rng.uniform(-20, 20, k), rng.uniform(-20, 20, k), np.full(k, -1.7)]
    wall_x = np.c_[np.full(k, 15.0), rng.uniform(-20, 20, k), rng.uniform(-1.7, 4, k)]
    wall_y = np.c_[rng.uniform(-20, 20, k), np.full(k, 12.0), rng.uniform(-1.7, 4, k)]
    wall_y2 = np.c_[rng.uniform(-20, 20, n - 3 * k), np.full(n - 3 * k, -10.0), rng.uniform(-1.7, 4, n - 3 * k)]
    return np.vstack([floor, wall_x, wall_y, wall_y2])


def small_pose(tx=0.5, ty=0.1, tz=0.0, roll=0.0, pitch=0.0, yaw=0.02) -> np.ndarray:
    return make_se3(euler_to_rotation(np.array([roll, pitch, yaw])), np.array([tx, ty, tz]))


def write_fake_sequence(root: Path, sequence_id: str, n_frames: int = 5, n_points: int = 500, seed: int = 0,
                        Tr: np.ndarray | None = None) -> Path:
    """A tiny KITTI-layout sequence: straight trajectory, random points."""
    rng = np.random.default_rng(seed)
    write_sequence_meta(root, sequence_id, straight_trajectory(n_frames), Tr=Tr)
    for f in range(n_frames):
        pts = np.c_[rng.normal(0, 10, (n_points, 3)), rng.uniform(0, 1, n_points)].astype(np.float32)
        write_scan(root, sequence_id, f, pts)
    return root


# The smallest whole active loop (one strategy, one round, 1-epoch schedule) for end-to-end
# tests; format with root= and catalog=, replace {experiment} first.
TINY_LOOP_CONFIG = """
storage:
  root: {root}
data:
  catalog: {catalog}
itss:
  u: 2
ais:
  h: 1
  n_augmentations: 3
strategy:
  names: [activelo]
  rounds: 1
  epochs_init: 1
  epochs_round: 1
preprocessing:
  n_points: 256
tracking:
  experiment: {experiment}
"""


def one_error_line(r) -> str:
    """The CLI failed with exit 1 and exactly one line on stderr starting 'error:' (no traceback)."""
    assert r.returncode == 1, (r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
    return errors[0]


def copy_pool(src_catalog: Path, dst: Path) -> Path:
    """A private copy of the tiny pool (files and a catalog pointing at them) a test may damage."""
    import shutil

    import pyarrow as pa

    from activelo_dist.data.catalog import read_catalog, write_catalog

    shutil.copytree(src_catalog.parent, dst)
    t = read_catalog(src_catalog)
    t = t.set_column(t.column_names.index("root"), "root", pa.array([str(dst)] * t.num_rows))
    return write_catalog(t, dst / "catalog.parquet")


def run_tiny_loop(tmp: Path, experiment: str, catalog: Path, edit=lambda text: text, timeout: int = 900):
    """`activelo run` of TINY_LOOP_CONFIG (rooted at ``tmp/root``, ``edit`` applied to its text) in a
    subprocess, without the caller's MLflow URI; asserts it finished. Returns (root, cfg path, env)."""
    import os
    import subprocess
    import sys

    text = edit(TINY_LOOP_CONFIG.replace("{experiment}", experiment).format(root=tmp / "root", catalog=catalog))
    cfg = tmp / "cfg.yaml"
    cfg.write_text(text)
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "ACTIVELO_MLFLOW_URI")}
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "run", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=timeout, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp / "root", cfg, env
