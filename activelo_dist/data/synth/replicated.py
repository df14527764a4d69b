"""A large pool for scale tests: N tiny sequences replicating a few ray-cast-free base scenes.

The base sequences are synthetic scenes (a floor, two walls, a few poles: planar structure for s_o
and normals) seen from a short drive; the N sequences ``p0000000…`` replicate them under new ids
with their scans hard-linked (the pool costs inodes, not bytes) and their own perturbed poses (a
random rigid placement plus centimetre noise per frame, so every sequence has its own s_o and
speed). ``benchmarks/perf/pool_scale.py`` and ``benchmarks/perf/scoring_work.py`` measure on it;
tests build small ones.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

N_BASE = 4  # distinct base sequences the pool replicates


def _base_scene(rng: np.random.Generator, n: int) -> np.ndarray:
    """World points: a floor, two walls and a few poles (planar structure for s_o and normals)."""
    k = n // 4
    floor = np.c_[rng.uniform(-30, 30, k), rng.uniform(-15, 15, k), np.full(k, -1.7) + rng.normal(0, 0.02, k)]
    wall_a = np.c_[rng.uniform(-30, 30, k), np.full(k, 8.0 + rng.uniform(-2, 2)), rng.uniform(-1.7, 4, k)]
    wall_b = np.c_[rng.uniform(-30, 30, k), np.full(k, -7.0 + rng.uniform(-2, 2)), rng.uniform(-1.7, 4, k)]
    m = n - 3 * k
    centres = rng.uniform([-25, -6], [25, 6], (6, 2))
    c = centres[rng.integers(0, len(centres), m)]
    ang = rng.uniform(0, 2 * np.pi, m)
    poles = np.c_[c[:, 0] + 0.3 * np.cos(ang), c[:, 1] + 0.3 * np.sin(ang), rng.uniform(-1.7, 3, m)]
    return np.vstack([floor, wall_a, wall_b, poles])


def _yaw_pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def make_base(out: Path, n_scans: int, n_points: int, seed: int = 0) -> list[dict]:
    """N_BASE base sequences: their scans (sensor frame) as .bin files and their poses."""
    rng = np.random.default_rng(seed)
    bases = []
    for b in range(N_BASE):
        world = _base_scene(rng, 3 * n_points)
        step = rng.uniform(0.6, 1.6)  # m per frame (6-16 m/s at 10 Hz)
        yaw_rate = rng.uniform(-0.05, 0.05)
        T = np.stack([_yaw_pose(f * step, 0.0, f * yaw_rate) for f in range(n_scans)])  # [S, 4, 4]
        files = []
        for f in range(n_scans):
            local = (np.linalg.inv(T[f]) @ np.c_[world, np.ones(len(world))].T).T[:, :3]
            keep = np.flatnonzero(np.linalg.norm(local[:, :2], axis=1) < 25.0)
            keep = rng.choice(keep, size=min(n_points, len(keep)), replace=False)
            pts = np.c_[local[keep], rng.uniform(0, 1, len(keep))].astype(np.float32)
            p = out / f"base{b}_{f:06d}.bin"
            pts.tofile(p)
            files.append(p)
        bases.append({"T_world_lidar": T, "files": files})
    return bases


def make_pool(root: Path, n: int, n_scans: int = 3, n_points: int = 2000, seed: int = 0) -> Path:
    """A KITTI-layout pool of ``n`` sequences ``p0000000…`` replicating the base sequences."""
    from activelo_dist.data.kitti import write_sequence_meta

    root = Path(root)
    base_dir = root / "_base"
    base_dir.mkdir(parents=True, exist_ok=True)
    bases = make_base(base_dir, n_scans, n_points, seed)
    rng = np.random.default_rng(seed + 1)
    for i in range(n):
        sid = f"p{i:07d}"
        b = bases[i % N_BASE]
        x, y = rng.uniform(-1000, 1000, 2)  # same draws, in the same order, as before
        place = _yaw_pose(float(x), float(y), float(rng.uniform(-np.pi, np.pi)))
        noise = np.tile(np.eye(4), (n_scans, 1, 1))
        noise[:, :3, 3] = rng.normal(0, 0.03, (n_scans, 3))  # 3 cm per frame: own s_o and speed
        write_sequence_meta(root, sid, place @ b["T_world_lidar"] @ noise)
        vel = root / "sequences" / sid / "velodyne"
        vel.mkdir(parents=True, exist_ok=True)
        for f, src in enumerate(b["files"]):
            dst = vel / f"{f:06d}.bin"
            try:
                os.link(src, dst)
            except OSError:  # a filesystem without hard links: copy
                shutil.copyfile(src, dst)
    return root
