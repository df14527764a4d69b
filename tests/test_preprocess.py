"""Scan preprocessing (crop, ground, voxel, normals, fixed size) and the on-disk ScanCache."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from activelo_dist.config import load_config
from activelo_dist.data.kitti import read_scan, write_scan
from activelo_dist.data.preprocess import (
    PreprocessParams,
    ScanCache,
    crop_range,
    eig_sym3,
    estimate_normals,
    frame_seed,
    params_key,
    preprocess_params,
    preprocess_scan,
    voxel_downsample,
)
from activelo_dist.errors import DataError


def box_room(n: int = 20000, seed: int = 0) -> np.ndarray:
    """Ground at z = -1.7 and four walls at |x| = 15, |y| = 12, seen from the origin."""
    rng = np.random.default_rng(seed)
    k = n // 5
    g = np.c_[rng.uniform(-15, 15, k), rng.uniform(-12, 12, k), np.full(k, -1.7)]
    wx = np.c_[np.repeat([-15.0, 15.0], k // 2), rng.uniform(-12, 12, 2 * (k // 2)), rng.uniform(-1.7, 3, 2 * (k // 2))]
    wy = np.c_[rng.uniform(-15, 15, 2 * k), np.repeat([-12.0, 12.0], k), rng.uniform(-1.7, 3, 2 * k)]
    pts = np.vstack([g, wx, wy])
    return np.c_[pts, rng.uniform(0, 1, len(pts))].astype(np.float32)


def test_fixed_size_deterministic_and_seeded():
    pts = box_room()
    a = preprocess_scan(pts, n_points=300, seed=1)
    b = preprocess_scan(pts, n_points=300, seed=1)
    c = preprocess_scan(pts, n_points=300, seed=2)
    assert a["xyz"].shape == (300, 3) and a["normals"].shape == (300, 3)
    assert a["xyz"].dtype == np.float32 and a["normals"].dtype == np.float32
    np.testing.assert_array_equal(a["xyz"], b["xyz"])
    assert not np.array_equal(a["xyz"], c["xyz"])
    assert len(np.unique(a["xyz"], axis=0)) == 300  # enough points: no repeats
    assert frame_seed(0, "07", 3) == frame_seed(0, "07", 3) != frame_seed(0, "07", 4)


def test_normals_are_unit_correct_and_face_the_sensor():
    out = preprocess_scan(box_room(), n_points=800, voxel_size_m=0.3, normal_radius_m=1.0, seed=0)
    xyz, n = out["xyz"], out["normals"]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    assert ((n * xyz).sum(1) <= 1e-6).all()  # n . (0 - p) >= 0
    ground = np.abs(xyz[:, 2] + 1.7) < 0.05
    inner = ground & (np.abs(xyz[:, 0]) < 14) & (np.abs(xyz[:, 1]) < 11)
    assert inner.sum() > 50
    assert np.median(n[inner, 2]) > 0.99
    wall = np.abs(np.abs(xyz[:, 0]) - 15) < 0.05
    wall &= (np.abs(xyz[:, 1]) < 11) & (xyz[:, 2] > -1.0) & (xyz[:, 2] < 2.5)
    assert np.median(np.abs(n[wall, 0])) > 0.99
    assert (np.sign(n[wall, 0]) == -np.sign(xyz[wall, 0])).all()


def test_normals_agree_with_open3d_on_real_kitti(kitti_root):
    import open3d as o3d

    pts = read_scan(kitti_root / "sequences" / "05" / "velodyne" / "000000.bin")
    cloud = voxel_downsample(crop_range(pts[:, :3].astype(np.float64), 1.0, 60.0), 0.3)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
    pcd.orient_normals_towards_camera_location(np.zeros(3))
    sel = np.random.default_rng(0).choice(len(cloud), 2000, replace=False)
    ours = estimate_normals(cloud, cloud[sel], 1.0, 30)
    cos = (ours * np.asarray(pcd.normals)[sel]).sum(1)
    assert np.mean(cos > 0.99) > 0.97


def test_closed_form_eigen_matches_lapack_on_planes_lines_and_blobs():
    """``eig_sym3`` against ``numpy.linalg.eigh`` on covariances of every kind a scan gives: planes
    (the normal is defined), noisy lines and blobs, exact lines (λ1 = λ2: any normal orthogonal to
    the line), all-zero and huge/tiny scales."""
    rng = np.random.default_rng(0)
    covs = []
    for spread in ([1.0, 1.0, 1e-3], [2.0, 0.5, 0.01], [1.0, 1e-2, 1e-2], [1.0, 1.0, 1.0], [1e-8, 1e-8, 1e-11], [1e4, 3e3, 1.0]):
        for _ in range(200):
            Q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            pts = rng.normal(size=(12, 3)) * np.asarray(spread) @ Q.T
            covs.append(np.cov(pts.T, bias=True))
    line = np.outer([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])  # rank one: an exact line
    covs += [line, np.zeros((3, 3)), np.diag([0.0, 0.0, 5.0])]
    C = np.stack(covs)
    c6 = C[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    ev, v = eig_sym3(c6)
    ev_ref, vec_ref = np.linalg.eigh(C)
    scale = np.abs(C).reshape(len(C), 9).max(1)[:, None]
    assert np.all(np.abs(ev - ev_ref) <= 1e-7 * np.maximum(scale, 1e-300))
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0)
    # an eigenvector of the smallest eigenvalue wherever it is one: |A v - λ1 v| small
    resid = np.linalg.norm(np.einsum("nij,nj->ni", C, v) - ev_ref[:, :1] * v, axis=1)
    assert np.all(resid <= 1e-6 * np.maximum(scale[:, 0], 1e-300))
    gap = (ev_ref[:, 1] - ev_ref[:, 0]) / np.maximum(ev_ref[:, 2], 1e-300)
    defined = gap > 1e-3  # λ1 < λ2: the normal is unique up to sign
    cos = np.abs((v * vec_ref[:, :, 0]).sum(1))
    assert defined.sum() > 700 and cos[defined].min() > 1 - 1e-9


def test_whole_cloud_normals_equal_those_of_per_point_queries():
    """The dense target's normals (``query is cloud``: one pair search, a k query only where more
    than ``max_nn`` neighbours lie within the radius) equal those of the per-point query path."""
    rng = np.random.default_rng(5)
    cloud = voxel_downsample(box_room(30000, seed=5)[:, :3].astype(np.float64), 0.3)
    cloud = np.vstack([cloud, rng.uniform(-40, 40, (30, 3))])  # isolated echoes: fewer than 3 neighbours
    for max_nn in (5, 30):
        n_all, p_all = estimate_normals(cloud, cloud, 1.0, max_nn, return_planarity=True)
        n_q, p_q = estimate_normals(cloud, cloud.copy(), 1.0, max_nn, return_planarity=True)  # per-point queries
        assert np.allclose(p_all, p_q, atol=1e-9)
        defined = p_q > 1e-3
        assert defined.mean() > 0.5 and np.abs((n_all * n_q).sum(1))[defined].min() > 1 - 1e-9
        assert np.array_equal(p_all[-30:], np.zeros(30)) and np.array_equal(n_all[-30:], n_q[-30:])


def test_range_crop_ground_removal_and_padding():
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(-80, 80, (5000, 2)), rng.uniform(-1.8, 2.0, 5000)]
    out = preprocess_scan(pts, min_range_m=5.0, max_range_m=30.0, remove_ground=True, ground_height_m=-1.0,
                          voxel_size_m=0.5, n_points=400)
    r = np.linalg.norm(out["xyz"], axis=1)
    assert r.max() <= 30.0 + 1e-4 and r.min() > 4.0
    assert out["xyz"][:, 2].min() > -1.0 - 1e-4
    # Fewer points than asked: every point appears, the rest are repeats.
    few = rng.uniform(5, 10, (40, 3))
    o = preprocess_scan(few, n_points=100, voxel_size_m=0.01, normal_max_nn=5)
    assert o["xyz"].shape == (100, 3)
    assert len(np.unique(o["xyz"], axis=0)) == 40


def test_empty_after_crop_is_a_data_error():
    with pytest.raises(DataError, match="points left after the range crop"):
        preprocess_scan(np.full((100, 4), 200.0, np.float32), max_range_m=60.0)
    with pytest.raises(DataError, match=r"\[M, >=3\]"):
        preprocess_scan(np.zeros((10, 2)))


def test_params_from_config_and_hash():
    cfg = load_config(None, ["preprocessing.n_points=128", "preprocessing.voxel_size_m=0.5"])
    p = preprocess_params(cfg.preprocessing)
    assert isinstance(p, PreprocessParams) and p.n_points == 128 and p.voxel_size_m == 0.5
    assert params_key(p) == params_key(preprocess_params(cfg.preprocessing))
    assert params_key(p) != params_key(PreprocessParams(n_points=129, voxel_size_m=0.5))
    assert PreprocessParams.from_dict({**p.model_dump(), "unknown": 1}) == p


def test_scan_cache_computes_once_and_notices_a_rewritten_scan(tmp_path):
    root = tmp_path / "pool"
    write_scan(root, "a", 0, box_room(seed=0))
    params = PreprocessParams(n_points=200)
    cache = ScanCache(tmp_path / "cache", params)
    path = cache.path(root, "a", 0)
    assert not path.exists() and not cache.has(root, "a", 0)
    first = cache.get(root, "a", 0)
    assert path.is_file() and cache.has(root, "a", 0)
    assert path.parent.parent.parent.name == params_key(params)
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    mtime = path.stat().st_mtime_ns
    again = cache.get(root, "a", 0)
    assert path.stat().st_mtime_ns == mtime  # read back, not recomputed
    np.testing.assert_array_equal(first["xyz"], again["xyz"])
    # Same as computing without a cache, and a cache survives pickling (Ray workers).
    np.testing.assert_array_equal(ScanCache(None, params).get(root, "a", 0)["xyz"], first["xyz"])
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(cache)).get(root, "a", 0)["normals"], first["normals"])
    # Other parameters live in another folder.
    other = ScanCache(tmp_path / "cache", PreprocessParams(n_points=100))
    assert other.get(root, "a", 0)["xyz"].shape == (100, 3) and other.dir != cache.dir
    # A rewritten scan (new content) is recomputed, not served stale.
    write_scan(root, "a", 0, box_room(n=15000, seed=5))
    os.utime(root / "sequences" / "a" / "velodyne" / "000000.bin", ns=(1, 1))
    rewritten = cache.get(root, "a", 0)["xyz"].copy()
    assert not np.array_equal(rewritten, first["xyz"])
    # Even when the new content has the very same size (a scan edited in place, a millisecond later).
    scan = root / "sequences" / "a" / "velodyne" / "000000.bin"
    pts = read_scan(scan)
    pts[:, :3] += 5.0
    write_scan(root, "a", 0, pts)
    st = scan.stat()
    os.utime(scan, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert not np.allclose(cache.get(root, "a", 0)["xyz"], rewritten)
    # A corrupt cache file is recomputed with a warning.
    path.write_bytes(b"not an npz")
    assert cache.get(root, "a", 0)["xyz"].shape == (200, 3)


def test_scan_cache_errors_name_the_scan(tmp_path):
    cache = ScanCache(tmp_path / "cache", PreprocessParams())
    with pytest.raises(DataError, match=r"000007\.bin: scan file not found \(sequence s, frame 7\)"):
        cache.get(tmp_path, "s", 7)
    write_scan(tmp_path, "s", 1, np.full((10, 4), 500.0, np.float32))
    with pytest.raises(DataError, match=r"000001\.bin \(sequence s, frame 1\).*range crop"):
        cache.get(tmp_path, "s", 1)


def test_real_kitti_scan(kitti_root):
    cache = ScanCache(None, PreprocessParams(n_points=1024))
    out = cache.get(kitti_root, "01", 0)
    assert out["xyz"].shape == (1024, 3)
    assert np.linalg.norm(out["xyz"], axis=1).max() <= 60.0 + 1e-3
    # A large share of a KITTI scan is road: near the car, points below the sensor have upward normals.
    low = (out["xyz"][:, 2] < -1.4) & (np.linalg.norm(out["xyz"][:, :2], axis=1) < 20.0)
    assert low.sum() > 100
    assert np.mean(out["normals"][low, 2] > 0.9) > 0.8


@pytest.mark.parametrize("dense_max_points", [0, 300, 32768])
def test_sample_normals_are_those_of_the_cloud_at_the_sampled_points(dense_max_points):
    """Whether the sample's normals come from their own query or from the whole cloud's (the dense
    target), they are the PCA normals of the sampled points' neighbourhoods in the voxel cloud."""
    pts = box_room(3000, seed=4)
    out = preprocess_scan(pts, voxel_size_m=0.3, n_points=256, seed=1, dense_max_points=dense_max_points)
    cloud = voxel_downsample(pts[:, :3].astype(np.float64), 0.3)
    n, p = estimate_normals(cloud, out["xyz"].astype(np.float64), 1.0, 30, return_planarity=True)
    assert np.allclose(out["normals"], n, atol=1e-6) and np.allclose(out["planarity"], p, atol=1e-6)
    if dense_max_points:
        assert len(out["dense_xyz"]) == min(dense_max_points, len(cloud))


@pytest.mark.parametrize("dense_max_points", [0, 300, 32768])
def test_source_only_entry_holds_exactly_the_sample_of_the_full_one(tmp_path, dense_max_points):
    """``get(dense=False)`` (a scan used only as a source) stores the sample without the dense target,
    bit for bit the sample of the full entry; a full entry serves it when there is one, and a
    sample-only one never serves a caller that needs the dense target."""
    root = tmp_path / "pool"
    write_scan(root, "a", 0, box_room(3000, seed=7))
    write_scan(root, "a", 1, box_room(3000, seed=8))
    params = PreprocessParams(n_points=128, dense_max_points=dense_max_points)
    cache = ScanCache(tmp_path / "cache", params)
    light = cache.get(root, "a", 0, dense=False)
    assert not any(k.startswith("dense_") for k in light)
    if dense_max_points:
        assert cache.path(root, "a", 0, dense=False).is_file() and not cache.has(root, "a", 0)
    full = cache.get(root, "a", 0)  # needs the dense target: computed, not the sample-only entry
    assert cache.has(root, "a", 0) and ("dense_xyz" in full) == bool(dense_max_points)
    for key in ("xyz", "normals", "planarity"):
        np.testing.assert_array_equal(light[key], full[key])
        np.testing.assert_array_equal(light[key], ScanCache(None, params).compute(root, "a", 0, dense=False)[key])
    # a full entry serves a source request (read, not recomputed); it comes back without its dense arrays
    full1 = cache.get(root, "a", 1)
    mtime = cache.path(root, "a", 1).stat().st_mtime_ns
    src1 = cache.get(root, "a", 1, dense=False)
    assert cache.path(root, "a", 1).stat().st_mtime_ns == mtime and not any(k.startswith("dense_") for k in src1)
    np.testing.assert_array_equal(src1["normals"], full1["normals"])
    if dense_max_points:
        assert not cache.path(root, "a", 1, dense=False).exists()


def test_scan_entry_format_round_trips_and_refuses_other_files(tmp_path):
    from activelo_dist.data.preprocess import read_scan_arrays, write_scan_arrays

    arrays = {"xyz": np.arange(12, dtype=np.float32).reshape(4, 3), "stamp": np.array([5, 7], np.int64),
              "empty": np.zeros((0, 3), np.float32)}
    write_scan_arrays(tmp_path / "a.scan", arrays)
    back = read_scan_arrays(tmp_path / "a.scan")
    assert list(back) == list(arrays)
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype and np.array_equal(back[k], v)
    back["xyz"][0, 0] = 9.0  # writable, like np.load's arrays
    whole = (tmp_path / "a.scan").read_bytes()
    for bad in (b"not a scan file", whole[:-4], whole + b"\0"):
        (tmp_path / "b.scan").write_bytes(bad)
        with pytest.raises(ValueError):
            read_scan_arrays(tmp_path / "b.scan")
    with pytest.raises(ValueError, match="dtype"):
        write_scan_arrays(tmp_path / "c.scan", {"o": np.array([object()])})
