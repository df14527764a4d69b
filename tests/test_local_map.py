"""Local-map odometry: the voxel map (cap, pruning), its drift against frame to frame on a synthetic
drive, and `activelo odometry` (evo-format pose files, plot, metrics, one-line errors)."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from activelo_dist.data.local_map import VoxelMap, voxel_keys

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "synthetic-benchmark.pt"


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "activelo_dist", *args], capture_output=True, text=True, timeout=timeout)


def _pose(tx=0.0, ty=0.0, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = tx, ty
    return T


# ---------------------------------------------------------------------------------------------
# the map
# ---------------------------------------------------------------------------------------------
def test_voxel_cap_holds_and_keeps_the_oldest_points():
    m = VoxelMap(voxel_size_m=1.0, max_points_per_voxel=5, max_distance_m=1000.0)
    rng = np.random.default_rng(0)
    first = rng.uniform(0.01, 0.99, (3, 3))  # 3 points in voxel (0, 0, 0)
    assert m.add(np.eye(4), first) == 3
    for k in range(6):  # 6 more scans of 4 points each into that voxel, and 4 into voxels of their own
        pts = np.concatenate([rng.uniform(0.01, 0.99, (4, 3)), rng.uniform(0.01, 0.99, (4, 3)) + [[5.0 + k, 0, 0]]])
        m.add(np.eye(4), pts)
    counts = m.points_per_voxel()
    assert counts.max() == 5 and (counts <= 5).all()
    in0 = voxel_keys(m.xyz, 1.0) == voxel_keys(np.zeros((1, 3)), 1.0)[0]
    assert in0.sum() == 5
    np.testing.assert_allclose(m.xyz[in0][:3], first.astype(np.float32))  # the first scan's points stay
    # a voxel cap holds across poses: the same world point seen from a moved sensor
    T = _pose(2.0, 1.0, 0.3)
    world = np.array([[10.2, 10.2, 0.2]])
    local = (np.linalg.inv(T) @ np.r_[world[0], 1.0])[:3][None]
    for _ in range(8):
        m.add(T, local)
    assert (m.points_per_voxel() <= 5).all()
    assert np.isclose(np.linalg.norm(m.xyz - world.astype(np.float32), axis=1), 0, atol=1e-4).sum() == 5
    # the per-voxel counts agree with the points after pruning
    m.remove_far(np.array([0.0, 0.0, 0.0]))
    assert len(m) == len(m.keys) == len(m.normals) == len(m.planarity)


def test_range_pruning_and_add_range_limit():
    m = VoxelMap(voxel_size_m=0.5, max_points_per_voxel=20, max_distance_m=30.0, max_range_m=25.0)
    rng = np.random.default_rng(1)
    for k in range(10):  # a drive along x, 10 m a scan, points within 40 m of each sensor
        pts = rng.uniform(-40, 40, (3000, 3)) * [1, 1, 0.05]
        kept = m.add(_pose(10.0 * k), pts)
        assert kept <= int((np.linalg.norm(pts, axis=1) <= 25.0).sum())
        m.remove_far(np.array([10.0 * k, 0.0, 0.0]))
        d = np.linalg.norm(m.xyz - np.array([10.0 * k, 0, 0], np.float32), axis=1)
        assert d.max() <= 30.0 + 1e-4
    # everything near the last pose that the last scan added is still there
    assert (np.linalg.norm(m.xyz - np.array([90.0, 0, 0], np.float32), axis=1) < 5).sum() > 0
    assert m.xyz[:, 0].min() >= 90.0 - 30.0 - 1e-4
    # counts are consistent after pruning: re-adding to pruned voxels works up to the cap again
    far = np.array([[0.1, 0.1, 0.0]])
    for _ in range(25):
        m.add(_pose(0.0), far)
    assert (np.linalg.norm(m.xyz - far.astype(np.float32), axis=1) < 1e-5).sum() == 20


def _brute_nearest(m, q, bound):
    d = np.linalg.norm(q[:, None].astype(np.float64) - m.xyz[None].astype(np.float64), axis=2)
    j = d.argmin(1)
    return np.where(d[np.arange(len(q)), j] <= bound, d[np.arange(len(q)), j], np.inf), j


@pytest.mark.parametrize("search", ["incremental", "rebuild"])
def test_nearest_matches_brute_force_as_the_map_grows(search):
    """The incremental search (a tree of the map at its last rebuild + one of the points added since)
    finds the same nearest point as a brute-force search of the whole map, before any pruning."""
    m = VoxelMap(voxel_size_m=1.0, max_points_per_voxel=4, max_distance_m=1000.0, search=search, rebuild_fraction=0.5)
    rng = np.random.default_rng(3)
    for k in range(8):
        pts = rng.uniform(-10, 10, (400, 3))
        nrm = rng.normal(size=(400, 3))
        m.add(_pose(3.0 * k, 0.0, 0.1 * k), pts, nrm, rng.uniform(0, 1, 400))
        q = rng.uniform(-12, 32, (300, 3))
        dist, xyz, n, pl = m.nearest(q, 1.5)
        d_ref, j = _brute_nearest(m, q, 1.5)
        np.testing.assert_array_equal(np.isfinite(dist), np.isfinite(d_ref))
        ok = np.isfinite(dist)
        np.testing.assert_allclose(dist[ok], d_ref[ok], atol=1e-5)
        np.testing.assert_allclose(xyz[ok], m.xyz[j[ok]], atol=1e-6)
        np.testing.assert_allclose(n[ok], m.normals[j[ok]], atol=1e-6)
        np.testing.assert_allclose(pl[ok], m.planarity[j[ok]])
        assert (pl[~ok] == 0).all() and (n[~ok] == 0).all()
    assert 1 < m.rebuilds < 8 if search == "incremental" else m.rebuilds == 8
    # pruned points leave the search at the next rebuild
    m.remove_far(np.array([0.0, 0.0, 0.0]))
    m.max_distance_m = 5.0
    m.remove_far(np.array([0.0, 0.0, 0.0]))
    m._rebuild()
    dist, *_ = m.nearest(np.array([[20.0, 0.0, 0.0]]), 3.0)
    assert not np.isfinite(dist).any()


def test_describe_is_asked_for_the_kept_points_only():
    m = VoxelMap(voxel_size_m=1.0, max_points_per_voxel=2, max_distance_m=100.0, max_range_m=8.0)
    rng = np.random.default_rng(4)
    pts = np.concatenate([rng.uniform(-3, 3, (400, 3)), rng.uniform(-10, 10, (100, 3))])  # dense voxels and far points
    asked = []

    def describe(idx):
        asked.append(idx)
        return np.tile([0.0, 0.0, 1.0], (len(idx), 1)), np.full(len(idx), 0.5)

    kept = m.add(_pose(1.0, 2.0, 0.5), pts, describe=describe)
    assert len(asked) == 1 and len(asked[0]) == kept == len(m)
    assert (np.linalg.norm(pts[asked[0]], axis=1) <= 8.0).all()  # within the range limit
    T = _pose(1.0, 2.0, 0.5)
    np.testing.assert_allclose(m.xyz, (pts[asked[0]] @ T[:3, :3].T + T[:3, 3]).astype(np.float32), atol=1e-5)
    np.testing.assert_allclose(m.normals, np.tile([0.0, 0.0, 1.0], (kept, 1)), atol=1e-6)  # rotated about z
    kept2 = m.add(_pose(1.0, 2.0, 0.5), pts + 0.01, describe=describe)  # again: only voxels not yet full take any
    assert 0 < kept2 < kept and len(asked) == 2 and len(asked[1]) == kept2 and len(m) == kept + kept2
    assert (m.points_per_voxel() <= 2).all()


def test_prepare_scan_has_the_preprocessing_sample_and_lazy_normals(kitti_root):
    """``prepare_scan`` (local map) gives the very sample of ``preprocess_scan`` and, on demand, the dense
    normals of the points asked for (as the full preprocessing computes them for every point)."""
    from activelo_dist.data.kitti import read_scan
    from activelo_dist.data.local_map import prepare_scan
    from activelo_dist.data.preprocess import PreprocessParams, preprocess_scan, scan_file

    pts = read_scan(scan_file(kitti_root, "03", 0), 4)
    pp = PreprocessParams()
    full = preprocess_scan(pts, **{**pp.model_dump(), "seed": 11})
    lazy = prepare_scan(pts, pp, 11)
    for k in ("xyz", "normals", "planarity", "dense_xyz"):
        np.testing.assert_array_equal(lazy[k], full[k])
    idx = np.arange(0, len(full["dense_xyz"]), 7)
    n, pl = lazy["describe"](idx)
    np.testing.assert_allclose(np.abs((n * full["dense_normals"][idx]).sum(1)), 1.0, atol=1e-4)
    np.testing.assert_allclose(pl, full["dense_planarity"][idx], atol=1e-4)


# ---------------------------------------------------------------------------------------------
# drift on a synthetic drive
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def synthetic_drive(tmp_path_factory):
    from activelo_dist.data.synth.generate import generate_sequence
    from activelo_dist.data.synth.presets import (
        BENCH32,
        SceneSpec,
        SequenceSpec,
        TrafficSpec,
        TrajectorySpec,
        WeatherSpec,
    )

    root = tmp_path_factory.mktemp("drive")
    spec = SequenceSpec(sequence_id="drive0", index=0, seed=7, sensor=BENCH32, weather=WeatherSpec(kind="clear"),
                        scene=SceneSpec(scene_type="suburban"), traffic=TrafficSpec(n_vehicles=0, n_pedestrians=0),
                        trajectory=TrajectorySpec(source="procedural", n_scans=25, style="city", cruise_speed_mps=10.0,
                                                  stop_prob=0.0), write_labels=False)
    generate_sequence(spec, root, nthreads=1)
    return root


def test_local_map_drifts_less_than_frame_to_frame(synthetic_drive):
    """~10 s on a free machine (two 25-scan runs of the net and one through the evaluate predictor)."""
    import torch

    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.model.infer import load_checkpoint, predict_sequence
    from activelo_dist.model.local_map import predict_sequence_local_map

    torch.set_num_threads(1)
    model, meta = load_checkpoint(SHIPPED)
    seq = KittiSequence(synthetic_drive, "drive0")
    gt = seq.poses[seq.scan_frames]
    gt = np.linalg.inv(gt[0]) @ gt
    assert np.linalg.norm(gt[-1, :3, 3]) > 20.0  # a real drive, not a standstill

    def err(T):
        return np.linalg.norm(gt[:, :3, 3] - T[:, :3, 3], axis=1)

    e_f2f = err(predict_sequence(model, meta, synthetic_drive, "drive0"))
    T_map = predict_sequence_local_map(model, meta, synthetic_drive, "drive0")
    e_map = err(T_map)
    # seen: final 0.90 m frame to frame against 0.08 m on the map (40 scans of a like drive)
    assert e_map[-1] < 0.5 * e_f2f[-1], (e_map[-1], e_f2f[-1])
    assert e_map.mean() < 0.5 * e_f2f.mean(), (e_map.mean(), e_f2f.mean())
    # `evaluate` takes the mode from the config (model.inference), through the same code
    from activelo_dist.config import load_config
    from activelo_dist.pipeline.evaluate import checkpoint_predictor

    cfg = load_config([], ["model.inference=local_map", "preprocessing.cache=false"])
    pred = checkpoint_predictor(cfg, SHIPPED)
    assert pred.label.endswith(":local_map")
    np.testing.assert_allclose(pred.predict(str(synthetic_drive), "drive0"), T_map, atol=1e-9)
    cfg = load_config([], ["preprocessing.cache=false"])
    assert checkpoint_predictor(cfg, SHIPPED).inference == "frame_to_frame"


def test_plain_icp_on_the_map_registers_the_drive(synthetic_drive):
    """The no-learned-weights reference: the project's solver against the same map."""
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.model.infer import load_checkpoint
    from activelo_dist.model.local_map import predict_sequence_local_map

    _, meta = load_checkpoint(SHIPPED)
    seq = KittiSequence(synthetic_drive, "drive0")
    gt = seq.poses[seq.scan_frames]
    gt = np.linalg.inv(gt[0]) @ gt
    T = predict_sequence_local_map(None, meta, synthetic_drive, "drive0", method="icp")
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    assert np.linalg.norm(gt[-1, :3, 3] - T[-1, :3, 3]) < 0.05 * path


def test_coarse_first_registers_the_first_fast_pair_that_the_map_alone_misses(kitti_root):
    """Real KITTI 01 (highway, ~1 m a frame): the second scan has no velocity to predict from, so the
    dense refinement alone (``coarse="none"``) starts 1 m off with a 1 m gate and comes up short (seen:
    0.76 m of 1.00 m); ``"first"`` (default) runs the pyramid levels for that scan only."""
    import torch

    from activelo_dist.config import LocalMapConfig
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.model.infer import load_checkpoint
    from activelo_dist.model.local_map import predict_sequence_local_map

    torch.set_num_threads(1)
    assert LocalMapConfig().coarse == "first"
    model, meta = load_checkpoint(SHIPPED)
    seq = KittiSequence(kitti_root, "01")
    gt = seq.poses[seq.scan_frames]
    step_gt = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    assert step_gt.min() > 0.9

    def steps(coarse):
        T = predict_sequence_local_map(model, meta, kitti_root, "01", {"coarse": coarse})
        return np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)

    assert np.abs(steps("first") - step_gt).max() < 0.1
    assert step_gt[0] - steps("none")[0] > 0.15  # seen: 0.24 m short with the shipped model, 0.72 with the one before


# ---------------------------------------------------------------------------------------------
# `activelo odometry`
# ---------------------------------------------------------------------------------------------
def read_kitti_format(path: Path) -> np.ndarray:
    """evo's KITTI format (file_interface.read_kitti_poses_file): 12 numbers a line, 3x4 row-major."""
    rows = np.loadtxt(path, ndmin=2)
    assert rows.shape[1] == 12
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    return T


def read_tum_format(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """evo's TUM format (file_interface.read_tum_trajectory_file): ``t x y z qx qy qz qw``."""
    from scipy.spatial.transform import Rotation

    rows = np.loadtxt(path, ndmin=2)
    assert rows.shape[1] == 8
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1.0, atol=1e-6)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(rows[:, 4:]).as_matrix()
    T[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0], T


def _check_outputs(out: Path, n: int, Tr: np.ndarray | None):
    from activelo_dist.data.kitti import lidar_to_cam

    T_kitti = read_kitti_format(out / "poses_kitti.txt")
    t, T_tum = read_tum_format(out / "poses_tum.txt")
    assert len(T_kitti) == len(T_tum) == n
    assert (np.diff(t) > 0).all()
    R = T_kitti[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.tile(np.eye(3), (n, 1, 1)), atol=1e-6)
    # the two files hold the same trajectory (KITTI in the ground truth's camera-0 convention)
    np.testing.assert_allclose(T_kitti, lidar_to_cam(T_tum, Tr) if Tr is not None else T_tum, atol=1e-5)
    assert np.linalg.norm(T_tum[-1, :3, 3]) > 0.5  # the car moved (KITTI: ~0.8 m a frame)
    png = (out / "trajectory.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


@pytest.mark.slow  # 14 s on a free machine, ~50 s loaded: three processes that load torch, real scans
def test_odometry_on_real_kitti_with_and_without_ground_truth(kitti_root, tmp_path):
    from activelo_dist.data.kitti import KittiSequence

    seq = kitti_root / "sequences" / "03"
    out = tmp_path / "gt"
    r = run("odometry", str(seq), "--checkpoint", str(SHIPPED), "--out", str(out), "--map")
    assert r.returncode == 0, r.stderr
    assert "frames/s" in r.stderr and "frames/s" in r.stdout
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("ground truth:"))
    assert "t_rel n/a" in line  # 5 scans, ~4 m: shorter than the shortest KITTI segment
    rpe = float(line.split("RPE")[1].split()[0])
    assert rpe < 0.1  # the reference: 0.039 m mean over the slice
    _check_outputs(out, 5, KittiSequence(kitti_root, "03").Tr)
    assert (out / "map.ply").read_bytes().startswith(b"ply\n")
    # the same scans without ground truth (nor calib, nor times): LiDAR-frame poses, no metrics
    bare = tmp_path / "bare" / "sequences" / "x1"
    (bare / "velodyne").mkdir(parents=True)
    for f in range(3):
        shutil.copy(seq / "velodyne" / f"{f:06d}.bin", bare / "velodyne")
    out2 = tmp_path / "nogt"
    r = run("odometry", str(bare), "--checkpoint", str(SHIPPED), "--out", str(out2), "--mode", "frame_to_frame")
    assert r.returncode == 0, r.stderr
    assert "no ground truth" in r.stdout
    _check_outputs(out2, 3, None)


def test_odometry_bad_inputs_are_one_line(tmp_path, kitti_root):
    seq = kitti_root / "sequences" / "03"
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    r = run("odometry", str(seq), "--checkpoint", str(bad), "--out", str(tmp_path / "o1"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "bad.pt" in r.stderr, r.stderr
    empty = tmp_path / "e" / "sequences" / "00"
    (empty / "velodyne").mkdir(parents=True)
    r = run("odometry", str(empty), "--checkpoint", str(SHIPPED), "--out", str(tmp_path / "o2"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "no scans" in r.stderr, r.stderr
    shutil.copy(seq / "velodyne" / "000000.bin", empty / "velodyne")
    r = run("odometry", str(empty), "--checkpoint", str(SHIPPED), "--out", str(tmp_path / "o3"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "one scan" in r.stderr, r.stderr
    r = run("odometry", str(tmp_path / "missing"), "--checkpoint", str(SHIPPED), "--out", str(tmp_path / "o4"))
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "not found" in r.stderr, r.stderr
