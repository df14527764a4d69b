"""`activelo data import`: bags written with rosbags' own writer (ROS 1, ROS 2 sqlite3, ROS 2 MCAP,
a plain .mcap), PCD/PLY/bin folders; imported points equal the source points exactly."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_helpers import LAYOUTS, odometry, pointcloud2, typestore_for, write_bag

from activelo_dist.core.se3 import se3_exp, se3_inverse
from activelo_dist.data.catalog import read_catalog
from activelo_dist.data.importer import ImportOptions, import_source, imported_catalog
from activelo_dist.data.kitti import KittiSequence, load_poses_file, read_scan
from activelo_dist.errors import DataError

KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti" / "sequences" / "00" / "velodyne"
WADS = Path(__file__).resolve().parents[2] / "shared" / "data" / "wads" / "sequences" / "36" / "velodyne"
T0 = 1_700_000_000_123_456_789  # ns: real-looking epoch stamps (float seconds would lose the ns)
PC2 = "sensor_msgs/msg/PointCloud2"


def _real_scans(folder: Path, n: int):
    if not folder.is_dir():
        pytest.skip(f"{folder} not found (the shared KITTI / WADS data sit beside the repository)")
    return [read_scan(f, 4) for f in sorted(folder.glob("*.bin"))[:n]]


def _bag(tmp_path, kind, scans, layout="velodyne", stamps=None, topic="/points", extra=None, **kw):
    ts = typestore_for(kind)
    stamps = stamps if stamps is not None else [T0 + i * 100_000_000 for i in range(len(scans))]
    # recorded (log) time in message order, header stamps as given (reordered headers stay reordered)
    topics = {topic: [(T0 + i * 100_000_000, pointcloud2(ts, s, t, layout, **kw), PC2)
                      for i, (t, s) in enumerate(zip(stamps, scans, strict=True))]}
    topics.update(extra(ts) if extra else {})
    name = f"{kind}_{layout}" + (".bag" if kind == "ros1" else "")
    return write_bag(tmp_path / name, kind, topics), stamps


def _imported(out, sid):
    seq = KittiSequence(out, sid)
    return seq, [np.fromfile(seq.scan_path(int(f)), dtype=np.float32).reshape(-1, 4) for f in seq.scan_frames]


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap", "mcapfile"])
@pytest.mark.parametrize("data,layout", [("kitti", "velodyne"), ("wads", "ouster")])
def test_bag_points_and_stamps_are_exact(tmp_path, kind, data, layout):
    scans = _real_scans(KITTI, 3) if data == "kitti" else _real_scans(WADS, 2)
    bag, stamps = _bag(tmp_path, kind, scans, layout)
    s = import_source(bag, tmp_path / "out")
    assert s.status == "imported", s.error
    assert s.kind == {"ros1": "ros1", "sqlite3": "ros2", "mcap": "ros2", "mcapfile": "mcap"}[kind]
    seq, got = _imported(tmp_path / "out", s.sequences[0])
    assert s.sequences == [f"{kind}_{layout}"] and len(got) == len(scans)
    for a, b in zip(got, scans, strict=True):
        assert a.dtype == np.float32 and np.array_equal(a, b)
    meta = json.loads((seq.seq_dir / "import.json").read_text())
    assert meta["first_stamp_ns"] == stamps[0] and meta["topic"] == "/points"
    np.testing.assert_allclose(seq.times, (np.asarray(stamps) - stamps[0]) * 1e-9, atol=1e-9)
    assert np.array_equal(seq.Tr, np.eye(4)) and not seq.has_poses


@pytest.mark.parametrize("layout", ["livox", "double"])
def test_livox_and_float64_layouts(tmp_path, layout):
    rng = np.random.default_rng(1)
    scans = [rng.normal(0, 20, (500, 4)).astype(np.float32) for _ in range(2)]
    s = import_source(_bag(tmp_path, "mcap", scans, layout)[0], tmp_path / "out")
    _, got = _imported(tmp_path / "out", s.sequences[0])
    for a, b in zip(got, scans, strict=True):
        assert np.array_equal(a, b)  # float64 coordinates of float32 values: exact too
    assert LAYOUTS[layout][1] in (26, 28)


def test_big_endian_and_not_dense(tmp_path):
    rng = np.random.default_rng(2)
    scans = [rng.normal(0, 20, (400, 4)).astype(np.float32) for _ in range(2)]
    scans[1][::7, :3] = np.nan  # invalid returns of a not-dense cloud
    s = import_source(_bag(tmp_path, "sqlite3", scans, bigendian=True, is_dense=False)[0], tmp_path / "out")
    assert s.status == "imported", s.error
    _, got = _imported(tmp_path / "out", s.sequences[0])
    assert np.array_equal(got[0], scans[0])
    keep = np.isfinite(scans[1][:, 0])
    assert len(got[1]) == keep.sum() < 400 and np.array_equal(got[1], scans[1][keep])


def test_pose_topic_is_interpolated_on_se3_at_the_scan_stamps(tmp_path):
    """Poses of a constant twist: the SE(3) geodesic between samples is the motion itself."""
    xi = np.array([8.0, 0.5, 0.1, 0.02, 0.01, 0.4])  # per second: m/s and rad/s
    pose_stamps = [T0 - 50_000_000 + k * 70_000_000 for k in range(12)]  # 14.3 Hz, offset from the scans

    def T_at(t_ns):
        return se3_exp(xi * (t_ns - T0) * 1e-9)

    def extra(ts):
        return {"/odom": [(t, odometry(ts, T_at(t), t), "nav_msgs/msg/Odometry") for t in pose_stamps]}

    rng = np.random.default_rng(3)
    scans = [rng.normal(0, 20, (300, 4)).astype(np.float32) for _ in range(9)]
    stamps = [T0 + k * 100_000_000 for k in range(9)]  # the last one, 0.8 s, is after the last pose (0.72 s)
    bag, _ = _bag(tmp_path, "ros1", scans, extra=extra, stamps=stamps)
    s = import_source(bag, tmp_path / "out", ImportOptions(pose_topic="/odom"))
    assert s.status == "imported" and s.pose_source == "topic" and s.n_dropped == 1, s
    seq, got = _imported(tmp_path / "out", s.sequences[0])
    assert len(got) == 8
    T = load_poses_file(seq.poses_path)
    want = se3_inverse(T_at(stamps[0]))[None] @ np.stack([T_at(t) for t in stamps[:8]])
    np.testing.assert_allclose(T, want, atol=1e-6)  # the pose file's 9 significant digits
    cat = imported_catalog(tmp_path / "out")
    assert cat.column("pose_source").to_pylist() == ["topic"]
    assert cat.column("length_m")[0].as_py() == pytest.approx(np.linalg.norm(want[-1, :3, 3]), rel=0.05)


def test_segments_split_and_metadata_recorded(tmp_path):
    rng = np.random.default_rng(4)
    scans = [rng.normal(0, 20, (200, 4)).astype(np.float32) for _ in range(7)]
    bag, _ = _bag(tmp_path, "mcap", scans)
    opts = ImportOptions(segment_frames=3, split="test", domain="snowy", weather="snow")
    s = import_source(bag, tmp_path / "out", opts)
    assert s.sequences == ["mcap_velodyne-000", "mcap_velodyne-001"] and s.n_dropped == 1  # the 1-scan tail
    s2 = import_source(bag, tmp_path / "out2", ImportOptions(segment_s=0.25))
    assert s2.sequences == ["mcap_velodyne-000", "mcap_velodyne-001"]  # 0-0.2 s, 0.3-0.5 s; 0.6 s alone: dropped
    assert s2.n_dropped == 1 and KittiSequence(tmp_path / "out2", "mcap_velodyne-001").n_scans == 3
    _, got = _imported(tmp_path / "out", "mcap_velodyne-001")
    assert all(np.array_equal(a, b) for a, b in zip(got, scans[3:6], strict=True))
    cat = imported_catalog(tmp_path / "out").to_pylist()
    assert {(r["split"], r["domain"], r["weather"], r["pose_source"], r["n_scans"]) for r in cat} == {
        ("test", "snowy", "snow", "none", 3)}
    assert all(r["length_m"] is None for r in cat)
    again = import_source(bag, tmp_path / "out", opts)  # a re-run skips the complete source
    assert again.status == "skipped" and again.sequences == s.sequences
    assert import_source(bag, tmp_path / "out", ImportOptions(segment_frames=2)).status == "imported"  # options changed


def test_pcd_ascii_binary_compressed_with_extra_fields_ply_and_bin(tmp_path):
    from plyfile import PlyData, PlyElement
    from pypcd4 import Encoding, PointCloud

    rng = np.random.default_rng(5)
    scans = [rng.normal(0, 20, (300, 4)).astype(np.float32) for _ in range(3)]
    for enc in ("ascii", "binary", "binary_compressed"):
        d = tmp_path / f"pcd_{enc}"
        d.mkdir()
        for k, s in enumerate(scans):
            ring = (np.arange(len(s)) % 32).astype(np.uint16)
            t = np.linspace(0, 0.1, len(s)).astype(np.float64)
            pc = PointCloud.from_points([s[:, 0], s[:, 1], s[:, 2], s[:, 3], ring, t],
                                        ("x", "y", "z", "intensity", "ring", "time"),
                                        (np.float32, np.float32, np.float32, np.float32, np.uint16, np.float64))
            pc.save(d / f"{1700000000 + k * 0.1:.6f}.pcd", encoding=Encoding(enc))
        s_ = import_source(d, tmp_path / "out")
        assert s_.status == "imported" and s_.kind == "pcd", s_.error
        seq, got = _imported(tmp_path / "out", f"pcd_{enc}")
        tol = 1e-5 if enc == "ascii" else 0  # ascii stores printed decimals
        for a, b in zip(got, scans, strict=True):
            np.testing.assert_allclose(a, b, atol=tol, rtol=tol)
        np.testing.assert_allclose(seq.times, [0.0, 0.1, 0.2], atol=1e-6)  # stamps from the file names
    d = tmp_path / "ply"
    d.mkdir()
    for k, s in enumerate(scans):
        v = np.array([tuple(r) + (7,) for r in s], dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "f4"),
                                                          ("ring", "u2")])
        PlyData([PlyElement.describe(v, "vertex")]).write(str(d / f"{k:06d}.ply"))
    (d / "times.txt").write_text("0.0\n0.1\n0.25\n")
    assert import_source(d, tmp_path / "out").status == "imported"
    seq, got = _imported(tmp_path / "out", "ply")
    assert all(np.array_equal(a, b) for a, b in zip(got, scans, strict=True))
    np.testing.assert_allclose(seq.times, [0.0, 0.1, 0.25])
    d = tmp_path / "bins" / "velodyne"
    d.mkdir(parents=True)
    for k, s in enumerate(scans):
        s.tofile(d / f"{k:06d}.bin")
    assert import_source(tmp_path / "bins", tmp_path / "out").sequences == ["bins"]
    _, got = _imported(tmp_path / "out", "bins")
    assert all(np.array_equal(a, b) for a, b in zip(got, scans, strict=True))


# ---- bad input: one line naming the file, nothing lost -------------------------------------------
def _scans(n=4, m=100):
    rng = np.random.default_rng(6)
    return [rng.normal(0, 20, (m, 4)).astype(np.float32) for _ in range(n)]


def test_topic_missing_or_ambiguous_lists_the_topics_with_counts(tmp_path):
    def extra(ts):
        return {"/other": [(T0 + k, pointcloud2(ts, s, T0 + k), PC2) for k, s in enumerate(_scans(2))]}

    bag, _ = _bag(tmp_path, "mcap", _scans(3), extra=extra)
    s = import_source(bag, tmp_path / "out")
    assert s.status == "failed" and not s.sequences
    assert s.error == f"{bag}: 2 PointCloud2 topics, choose one with --topic: /other (2 messages), /points (3 messages)"
    s = import_source(bag, tmp_path / "out", ImportOptions(topic="/velodyne_points"))
    assert s.error == (f"{bag}: no PointCloud2 topic '/velodyne_points'; PointCloud2 topics: /other (2 messages), "
                       "/points (3 messages)")
    assert import_source(bag, tmp_path / "out", ImportOptions(topic="/other")).sequences == ["mcap_velodyne"]
    assert not (tmp_path / "out" / ".partial").exists() or not any((tmp_path / "out" / ".partial").iterdir())


def test_truncated_and_corrupt_bags(tmp_path):
    bag, _ = _bag(tmp_path, "mcapfile", _scans(6))
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size * 2 // 3])
    s = import_source(bag, tmp_path / "out", ImportOptions(segment_frames=2))
    assert s.status == "failed" and s.error.startswith(f"{bag}: cannot open the mcap bag") and not s.sequences
    assert "\n" not in s.line() and s.line().endswith("nothing kept")
    # a ROS 2 sqlite3 bag that breaks part-way: the sequences completed before the break are kept
    bag, _ = _bag(tmp_path, "sqlite3", _scans(8, 2000))
    db = next(bag.glob("*.db3"))
    b = bytearray(db.read_bytes())
    k = int(len(b) * 0.6)
    b[k:k + 64] = b"\xff" * 64
    db.write_bytes(bytes(b))
    s = import_source(bag, tmp_path / "out", ImportOptions(segment_frames=2))
    assert s.status == "failed" and f"{bag}: corrupt or truncated after" in s.error
    assert len(s.sequences) >= 1 and "kept" in s.line()
    out_seqs = sorted(p.name for p in (tmp_path / "out" / "sequences").iterdir())
    assert out_seqs == s.sequences  # nothing half-written beside them
    for sid in out_seqs:
        assert KittiSequence(tmp_path / "out", sid).n_scans == 2
    assert not (tmp_path / "out" / ".import" / "sqlite3_velodyne.json").exists()  # a re-run tries again


@pytest.mark.parametrize("case,message", [
    ("no_xyz", r"message 0: PointCloud2 has no z field \(fields: \['intensity', 'x', 'y'\]\)"),
    ("empty", r"message 1: empty PointCloud2 \(width 0 x height 1\)"),
    ("duplicate", r"scan 2 header stamp \d+ ns is not after scan 1's \(\d+ ns\); stamps must increase"),
    ("backwards", r"scan 3 header stamp \d+ ns is not after scan 2's"),
])
def test_bad_clouds_and_stamps(tmp_path, case, message):
    scans = _scans(4)
    stamps = [T0 + i * 100_000_000 for i in range(4)]
    kw = {}
    if case == "no_xyz":
        kw["fields_override"] = [("x", 7, 0), ("y", 7, 4), ("intensity", 7, 16)]
    if case == "empty":
        scans[1] = scans[1][:0]
    if case == "duplicate":
        stamps[2] = stamps[1]
    if case == "backwards":
        stamps[3] = stamps[1]
    bag, _ = _bag(tmp_path, "mcap", scans, stamps=stamps, **kw)
    s = import_source(bag, tmp_path / "out")
    assert s.status == "failed"
    import re

    assert s.error.startswith(str(bag)) and re.search(message, s.error), s.error
    assert not (tmp_path / "out" / "sequences").exists()


def test_bad_pcd_files(tmp_path):
    d = tmp_path / "pcds"
    d.mkdir()
    head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\n"
    (d / "000000.pcd").write_text(head + "DATA binary_lzf\n" + "x" * 12)
    s = import_source(d, tmp_path / "out")
    assert s.status == "failed" and s.error.startswith(f"{d / '000000.pcd'}: not a readable PCD file"), s.error
    (d / "000000.pcd").write_text(head.replace("FIELDS x y z", "FIELDS a b c") + "DATA ascii\n1 2 3\n")
    s = import_source(d, tmp_path / "out")
    assert s.error == f"{d / '000000.pcd'}: no x/y/z field (fields: ['a', 'b', 'c'])", s.error


def test_out_that_is_an_input_and_unsupported_paths(tmp_path):
    from activelo_dist.pipeline.import_job import plan_sources

    d = tmp_path / "scans"
    d.mkdir()
    for k, s in enumerate(_scans(2)):
        s.tofile(d / f"{k:06d}.bin")
    with pytest.raises(DataError, match=r"--out .*scans: is or overlaps the input .*scans; write the import somewhere else"):
        plan_sources([d], d)
    with pytest.raises(DataError, match=r"is or overlaps the input"):
        plan_sources([d], d / "kitti")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DataError, match=r"notes\.txt: not a supported source \(a ROS 1 \.bag file"):
        plan_sources([tmp_path / "notes.txt"], tmp_path / "out")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"empty: not a supported source"):
        plan_sources([tmp_path / "empty"], tmp_path / "out")
    with pytest.raises(DataError, match=r"nope\.bag: not found"):
        plan_sources([tmp_path / "nope.bag"], tmp_path / "out")


def test_cli_bad_input_is_one_line_and_exit_1(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "data", "import", str(tmp_path / "notes.txt"),
                        "--out", str(tmp_path / "out"), "--no-ray"], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 1
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "notes.txt: not a supported source" in lines[0], r.stderr


@pytest.mark.ray
def test_ray_job_one_task_per_source_and_catalog(ray_local, tmp_path):
    from activelo_dist.pipeline.import_job import import_drives

    b1, _ = _bag(tmp_path, "mcap", _scans(3))
    b2, _ = _bag(tmp_path, "ros1", _scans(4))
    bad = tmp_path / "bad_velodyne"
    bad.mkdir()
    (bad / "000000.bin").write_bytes(b"abc")  # truncated scan
    lines = []
    summaries, cat = import_drives([b1, b2, bad], tmp_path / "out", ImportOptions(domain="snowy"),
                                   on_summary=lambda s: lines.append(s.line()))
    assert [s.status for s in summaries] == ["imported", "imported", "failed"]
    assert len(lines) == 3 and all("\n" not in ln for ln in lines)
    assert "000000.bin: size 3 bytes is not a multiple of the point size" in summaries[2].error
    table = read_catalog(cat)
    assert table.column("sequence_id").to_pylist() == ["mcap_velodyne", "ros1_velodyne"]
    assert table.column("domain").to_pylist() == ["snowy", "snowy"]
    assert table.column("n_scans").to_pylist() == [3, 4]
    again, _ = import_drives([b1, b2], tmp_path / "out", ImportOptions(domain="snowy"))
    assert [s.status for s in again] == ["skipped", "skipped"]
