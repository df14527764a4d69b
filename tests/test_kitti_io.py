"""KITTI-layout reader/writer: real data, round trips and every bad-input error."""

from pathlib import Path

import numpy as np
import pytest

from activelo_dist.core.se3 import relative_poses, rotation_angle, se3_inverse
from activelo_dist.data.kitti import (
    KittiSequence,
    cam_to_lidar,
    lidar_to_cam,
    load_calib_tr,
    load_poses_file,
    read_scan,
    write_kitti_poses,
)
from activelo_dist.errors import DataError
from tests.helpers import small_pose, write_fake_sequence

POSE_LINES = {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101, "07": 1101,
              "08": 4071, "09": 1591, "10": 1201}


def test_real_pose_files_load_with_right_counts(kitti_root):
    for sid, n in POSE_LINES.items():
        seq = KittiSequence(kitti_root, sid)
        assert seq.poses.shape == (n, 4, 4)
        assert seq.n_poses == n
        assert list(seq.scan_frames) == [0, 1, 2, 3, 4]
        assert len(seq.times) == n
        R = seq.poses[:, :3, :3]
        assert np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-4)


def test_lidar_frame_is_inv_tr_cam_tr(kitti_root):
    seq = KittiSequence(kitti_root, "01")
    Tr = load_calib_tr(kitti_root / "sequences/01/calib.txt")
    T_cam = load_poses_file(kitti_root / "poses/01.txt")
    assert np.allclose(seq.poses, np.linalg.inv(Tr) @ T_cam @ Tr)
    assert np.allclose(lidar_to_cam(cam_to_lidar(T_cam, Tr), Tr), T_cam)
    # In the LiDAR frame the car drives forward along +x (KITTI velodyne: x forward, z up).
    t = relative_poses(seq.poses[:20])[:, :3, 3]
    assert np.all(t[:, 0] > 0.5) and np.all(np.abs(t[:, 2]) < 0.2)


def test_real_scans_read_lazily(kitti_root):
    seq = KittiSequence(kitti_root, "03")
    pts = seq.load_scan(2)
    assert pts.dtype == np.float32 and pts.shape[1] == 4 and len(pts) > 50_000
    frames = [f for f, _ in seq.iter_scans()]
    assert frames == [0, 1, 2, 3, 4]


def _register_po2pl(src, tgt, init=np.eye(4), voxel=0.3):
    import open3d as o3d

    def pcd(p):
        c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[:, :3].astype(np.float64)))
        c = c.voxel_down_sample(voxel)
        c.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
        return c

    reg = o3d.pipelines.registration
    res = reg.registration_icp(pcd(src), pcd(tgt), 1.0, init, reg.TransformationEstimationPointToPlane(),
                               reg.ICPConvergenceCriteria(max_iteration=60))
    return res.transformation


def test_icp_on_real_scans_agrees_with_lidar_frame_ground_truth(kitti_root):
    """Consecutive real scans of 01-10, open3d point-to-plane ICP vs inv(Tr) T_cam Tr ground truth.

    Known quirk, measured here: at the start of sequence 08 the published ground truth climbs a
    constant 0.18 m per frame (a ~12 degree pitch of the motion) while the scans show a level road
    (ICP: z ~ 0.01 m per frame), so 08's pairs disagree by ~0.17 m, almost all of it vertical.
    Every other pair must agree within 0.10 m / 0.3 deg; the mean over all 40 pairs must match
    the reference run (0.034 m / 0.058 deg).
    """
    t_errs, r_errs, ids = [], [], []
    for sid in [f"{i:02d}" for i in range(1, 11)]:
        seq = KittiSequence(kitti_root, sid)
        T_rel = relative_poses(seq.poses[:5])
        scans = [seq.load_scan(f) for f in range(5)]
        for i in range(4):
            # T_i_{i+1} maps scan i+1 into frame i: source = scan i+1, target = scan i; identity start.
            T_est = _register_po2pl(scans[i + 1], scans[i])
            E = se3_inverse(T_rel[i]) @ T_est
            t_errs.append(np.linalg.norm(E[:3, 3]))
            r_errs.append(np.degrees(rotation_angle(E[:3, :3])))
            ids.append(sid)
            if sid == "08":
                # the disagreement is the ground truth's vertical climb
                assert abs(E[2, 3]) > 0.9 * np.linalg.norm(E[:3, 3])
    t_errs, r_errs, ids = np.array(t_errs), np.array(r_errs), np.array(ids)
    assert len(t_errs) == 40
    ok = ids != "08"
    assert t_errs[ok].max() < 0.10, t_errs
    assert r_errs.max() < 0.3, r_errs
    assert t_errs.mean() == pytest.approx(0.034, abs=0.01)
    assert r_errs.mean() == pytest.approx(0.058, abs=0.02)


def test_writer_round_trip(tmp_path):
    Tr = small_pose(0.1, -0.2, 0.3, 0.01, -0.02, 0.5)
    write_fake_sequence(tmp_path, "seq_a", n_frames=4, Tr=Tr)
    seq = KittiSequence(tmp_path, "seq_a")
    assert np.allclose(seq.Tr, Tr)
    assert seq.poses.shape == (4, 4, 4)
    assert np.allclose(seq.poses[:, 0, 3], [0, 1, 2, 3], atol=1e-6)
    assert seq.n_scans == 4 and seq.load_scan(0).shape == (500, 4)
    out = write_kitti_poses(tmp_path / "pred.txt", seq.poses, Tr)
    assert np.allclose(cam_to_lidar(load_poses_file(out), Tr), seq.poses, atol=1e-6)


# ---- bad input: one clear error naming the file and what was wrong --------------------------------
def test_bin_size_not_multiple_of_point_size(tmp_path):
    p = tmp_path / "000000.bin"
    np.zeros(4 * 10 + 1, dtype=np.float32).tofile(p)
    with pytest.raises(DataError, match=r"000000\.bin.*not a multiple of the point size"):
        read_scan(p)


def test_scan_without_finite_points(tmp_path):
    p = tmp_path / "000001.bin"
    np.full((10, 4), np.nan, dtype=np.float32).tofile(p)
    with pytest.raises(DataError, match=r"000001\.bin.*no finite points"):
        read_scan(p)


def test_nan_points_dropped_with_warning(tmp_path, caplog):
    p = tmp_path / "000002.bin"
    pts = np.ones((10, 4), dtype=np.float32)
    pts[3, 1] = np.inf
    pts[7, 0] = np.nan
    pts.tofile(p)
    with caplog.at_level("WARNING"):
        out = read_scan(p)
    assert out.shape == (8, 4)
    assert "dropped 2 of 10" in caplog.text


def test_five_column_points(tmp_path):
    p = tmp_path / "000003.bin"
    np.ones((7, 5), dtype=np.float32).tofile(p)
    assert read_scan(p, point_columns=5).shape == (7, 5)
    with pytest.raises(DataError, match="not a multiple"):
        read_scan(p, point_columns=4)


def test_pose_line_without_12_numbers(tmp_path):
    p = tmp_path / "07.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(DataError, match=r"07\.txt, line 2: expected 12 numbers.*found 11"):
        load_poses_file(p)


def test_crlf_pose_and_calib_accepted(tmp_path):
    p = tmp_path / "p.txt"
    p.write_bytes(b"1 0 0 0 0 1 0 0 0 0 1 0\r\n1 0 0 2 0 1 0 0 0 0 1 0\r\n")
    T = load_poses_file(p)
    assert T.shape == (2, 4, 4) and T[1, 0, 3] == 2
    c = tmp_path / "calib.txt"
    c.write_bytes(b"P0: 1 0 0 0 0 1 0 0 0 0 1 0\r\nTr: 1 0 0 0.5 0 1 0 0 0 0 1 0\r\n")
    assert load_calib_tr(c)[0, 3] == 0.5


def test_missing_tr(tmp_path):
    write_fake_sequence(tmp_path, "s", n_frames=2)
    calib = tmp_path / "sequences/s/calib.txt"
    calib.write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match=r"calib\.txt: no 'Tr' entry"):
        _ = KittiSequence(tmp_path, "s").poses


def test_scan_frame_without_pose(tmp_path):
    from activelo_dist.data.catalog import sequence_row_from_disk

    write_fake_sequence(tmp_path, "s", n_frames=3)
    np.ones((5, 4), dtype=np.float32).tofile(tmp_path / "sequences/s/velodyne/000007.bin")
    seq = KittiSequence(tmp_path, "s")
    with pytest.raises(DataError, match=r"000007\.bin: frame 7 has no pose.*3 poses"):
        seq.load_scan(7)
    with pytest.raises(DataError, match=r"000007\.bin: frame 7 has no pose"):
        sequence_row_from_disk(tmp_path, "s")


def test_pose_file_may_cover_more_frames_than_scans(tmp_path):
    write_fake_sequence(tmp_path, "s", n_frames=6)
    for f in (2, 3, 4, 5):
        (tmp_path / f"sequences/s/velodyne/{f:06d}.bin").unlink()
    seq = KittiSequence(tmp_path, "s")
    assert seq.n_poses == 6 and seq.n_scans == 2
    assert seq.consecutive_scan_pairs() == [(0, 1)]
    assert seq.trajectory_length_m() == pytest.approx(5.0)


def test_missing_sequence_folder(tmp_path):
    with pytest.raises(DataError, match="sequence folder not found"):
        KittiSequence(tmp_path, "nope")


def test_paths_are_reported(tmp_path):
    # sanity: errors carry the full path, so a user can find the file
    p = Path(tmp_path) / "deep" / "x.txt"
    with pytest.raises(DataError, match=str(p).replace(".", r"\.")):
        load_poses_file(p)
