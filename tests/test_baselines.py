"""Classical baselines recover known motions: a synthetic scene of planes and boxes, and real KITTI."""

from __future__ import annotations

import numpy as np
import pytest

from activelo_dist.config import BaselinesConfig
from activelo_dist.core.metrics import pair_errors
from activelo_dist.core.se3 import (
    euler_to_rotation,
    integrate_relative,
    make_se3,
    relative_poses,
    se3_inverse,
    transform_points,
)
from activelo_dist.data.baselines import (
    BASELINES,
    baseline_params,
    crop_range,
    get_baseline,
    run_baseline_sequence,
)
from activelo_dist.data.kitti import KittiSequence, write_scan, write_sequence_meta
from activelo_dist.errors import ConfigError, DataError


def _plane(rng, origin, u, v, len_u, len_v, density=12.0):
    """Points drawn uniformly on the rectangle ``origin + [0, len_u]·u + [0, len_v]·v`` (irregular:
    a regular grid would let point-to-point ICP lock onto lattice shifts)."""
    n = int(density * len_u * len_v)
    a, b = rng.uniform(0, len_u, n), rng.uniform(0, len_v, n)
    return origin + a[:, None] * u + b[:, None] * v + rng.normal(0, 0.003, (n, 3))


def _box(rng, centre, size):
    ex, ey, ez = np.eye(3)
    sx, sy, sz = size
    lo = np.asarray(centre, float) - np.asarray(size) / 2
    faces = [(lo, ex, ez, sx, sz), (lo + sy * ey, ex, ez, sx, sz), (lo, ey, ez, sy, sz),
             (lo + sx * ex, ey, ez, sy, sz), (lo + sz * ez, ex, ey, sx, sy)]
    return np.vstack([_plane(rng, o, u, v, lu, lv, 16.0) for o, u, v, lu, lv in faces])


def box_scene(seed: int = 0) -> np.ndarray:
    """A floor, two walls and four boxes of different sizes: every DoF is constrained. ``[M, 3]``."""
    rng = np.random.default_rng(seed)
    ex, ey, ez = np.eye(3)
    parts = [
        _plane(rng, np.array([-20.0, -20.0, -1.7]), ex, ey, 40.0, 40.0),
        _plane(rng, np.array([-20.0, 16.0, -1.7]), ex, ez, 40.0, 6.0),
        _plane(rng, np.array([22.0, -20.0, -1.7]), ey, ez, 36.0, 6.0),
    ]
    for c, s in [((5, 6, -0.7), (3, 2, 2)), ((-8, -5, 0.3), (2, 4, 4)), ((12, -9, -0.2), (4, 3, 3)),
                 ((-3, 10, -0.2), (1.5, 1.5, 3))]:
        parts.append(_box(rng, c, s))
    return np.vstack(parts)


REL = make_se3(euler_to_rotation(np.array([0.002, -0.003, 0.03])), np.array([0.9, 0.08, 0.02]))  # one frame
# Per-method tolerance per pair (m, deg). KISS-ICP registers a 1.5 m-voxel subsample against its
# map: its rotation is a little looser.
TOL = {"icp-po2pl": (0.005, 0.01), "vgicp": (0.005, 0.01), "icp-po2po": (0.01, 0.02), "kiss-icp": (0.01, 0.05)}


@pytest.fixture(scope="module")
def scene_scans():
    P = box_scene()
    T_gt = integrate_relative(np.tile(REL, (4, 1, 1)))  # [5, 4, 4], first = identity
    scans = [np.c_[transform_points(se3_inverse(T), P), np.ones(len(P))].astype(np.float32) for T in T_gt]
    return T_gt, scans


def test_registry_keys_and_validation():
    assert set(BASELINES) == {"icp-po2po", "icp-po2pl", "kiss-icp", "vgicp"}
    with pytest.raises(ConfigError, match="unknown baseline method 'loam'"):
        get_baseline("loam")
    ev = BaselinesConfig()
    for method in BASELINES:
        odom = get_baseline(method, baseline_params(method, ev))
        assert odom.name == method


@pytest.mark.parametrize("method", sorted(BASELINES))
def test_baseline_recovers_known_motion(method, scene_scans):
    T_gt, scans = scene_scans
    T_est = get_baseline(method, baseline_params(method, BaselinesConfig())).run(scans)
    assert T_est.shape == (5, 4, 4)
    np.testing.assert_allclose(T_est[0], np.eye(4), atol=1e-12)
    pt, pr = pair_errors(T_gt, T_est)
    tol_t, tol_r = TOL[method]
    assert pt.max() < tol_t, f"{method}: per-pair translation errors {pt}"
    assert pr.max() < tol_r, f"{method}: per-pair rotation errors {pr}"
    # and the recovered motion is the motion (not e.g. its inverse): 3.6 m travelled
    assert np.linalg.norm(T_est[-1, :3, 3] - T_gt[-1, :3, 3]) < 4 * tol_t


def test_run_on_kitti_layout_in_lidar_frame(tmp_path):
    """Files in the KITTI layout with a non-identity Tr: the baseline poses are LiDAR-frame poses."""
    P = box_scene(seed=1)
    T_gt = integrate_relative(np.tile(REL, (3, 1, 1)))
    Tr = make_se3(euler_to_rotation(np.array([-np.pi / 2, 0.0, -np.pi / 2])), np.array([0.0, -0.08, -0.27]))
    write_sequence_meta(tmp_path, "s0", T_gt, Tr=Tr)
    for f, T in enumerate(T_gt):
        write_scan(tmp_path, "s0", f, np.c_[transform_points(se3_inverse(T), P), np.zeros(len(P))])
    seq = KittiSequence(tmp_path, "s0")
    np.testing.assert_allclose(seq.poses, T_gt, atol=1e-8)
    T_est = run_baseline_sequence("icp-po2pl", baseline_params("icp-po2pl", BaselinesConfig()), tmp_path, "s0")
    pt, pr = pair_errors(seq.poses[seq.scan_frames], T_est)
    assert pt.max() < 0.01 and pr.max() < 0.02


def test_crop_and_empty_scan_errors(tmp_path):
    pts = np.array([[0.5, 0, 0, 1], [3, 0, 0, 1], [0, 70, 0, 1]], dtype=np.float32)
    assert crop_range(pts).shape == (3, 3)
    np.testing.assert_allclose(crop_range(pts, 1.0, 60.0), [[3, 0, 0]])
    odom = get_baseline("icp-po2pl", {"min_range_m": 1000.0})
    with pytest.raises(DataError, match="frame 7: 0 points left"):
        odom.register_frame(pts, frame=7)


def test_kitti_po2pl_per_pair_error(kitti_root):
    """The README reference: open3d po2pl (voxel 0.3 m) on the 40 pairs of 01-10: 0.034 m / 0.058°.

    Sequence 08 frames 0-4 carry a ground-truth quirk like 00's: the GT climbs 0.18 m per frame
    (a 22 % slope) while the scans show a level road; every registration method agrees on the
    level road, so there we check that the error is that vertical step and nothing else.
    """
    params = baseline_params("icp-po2pl", BaselinesConfig())
    all_t, all_r = [], []
    for sid in [f"{i:02d}" for i in range(1, 11)]:
        seq = KittiSequence(kitti_root, sid)
        T_gt = seq.poses[seq.scan_frames]
        T_est = run_baseline_sequence("icp-po2pl", params, kitti_root, sid)
        pt, pr = pair_errors(T_gt, T_est)
        assert len(pt) == seq.n_scans - 1
        assert pr.max() < 0.3, f"sequence {sid}: rotation errors {pr}"
        if sid == "08":
            dz_gt = relative_poses(T_gt)[:, 2, 3]
            dz_est = relative_poses(T_est)[:, 2, 3]
            assert np.all(dz_gt > 0.15) and np.all(np.abs(dz_est) < 0.05)
            E = se3_inverse(relative_poses(T_gt)) @ relative_poses(T_est)
            horizontal = np.linalg.norm(E[:, :2, 3], axis=1)
            assert horizontal.max() < 0.10, f"sequence 08: horizontal errors {horizontal}"
        else:
            assert pt.max() < 0.10, f"sequence {sid}: translation errors {pt}"
        all_t.extend(pt)
        all_r.extend(pr)
    assert len(all_t) == 40
    assert np.mean(all_t) == pytest.approx(0.034, abs=0.005)
    assert np.mean(all_r) == pytest.approx(0.058, abs=0.01)
