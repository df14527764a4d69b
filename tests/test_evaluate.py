"""Evaluation pipeline: JSON schema, KITTI pose-file round trip, pooling, Ray = in-process, CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from activelo_dist.config import load_config
from activelo_dist.core.se3 import (
    euler_to_rotation,
    integrate_relative,
    make_se3,
    se3_inverse,
    transform_points,
)
from activelo_dist.data.baselines import baseline_params, run_baseline_sequence
from activelo_dist.data.catalog import make_catalog, sequence_row_from_disk, write_catalog
from activelo_dist.data.kitti import (
    KittiSequence,
    cam_to_lidar,
    load_poses_file,
    write_kitti_poses,
    write_scan,
    write_sequence_meta,
)
from activelo_dist.errors import DataError
from activelo_dist.pipeline.evaluate import (
    evaluate_baseline,
    evaluate_predictor,
    files_predictor,
    plot_trajectories,
    render_table,
)

TR = make_se3(euler_to_rotation(np.array([-np.pi / 2, 0.0, -np.pi / 2])), np.array([0.0, -0.08, -0.27]))


def _scene(seed: int) -> np.ndarray:
    """Floor + two walls + a box, irregularly sampled (≈6k points: fast ICP)."""
    rng = np.random.default_rng(seed)

    def rect(o, u, v, lu, lv, dens=4.0):
        n = int(dens * lu * lv)
        return o + rng.uniform(0, lu, (n, 1)) * u + rng.uniform(0, lv, (n, 1)) * v

    ex, ey, ez = np.eye(3)
    return np.vstack([
        rect(np.array([-15.0, -15.0, -1.7]), ex, ey, 30, 30),
        rect(np.array([-15.0, 12.0, -1.7]), ex, ez, 30, 5, 8),
        rect(np.array([14.0, -15.0, -1.7]), ey, ez, 30, 5, 8),
        rect(np.array([3.0, -6.0, -1.7]), ey, ez, 3, 3, 20),
        rect(np.array([3.0, -6.0, -1.7]), ex, ez, 2, 3, 20),
    ])


def _write_scanned_sequence(root, sid, n, rel, seed):
    P = _scene(seed)
    T_gt = integrate_relative(np.tile(rel, (n - 1, 1, 1)))
    write_sequence_meta(root, sid, T_gt, Tr=TR)
    for f, T in enumerate(T_gt):
        write_scan(root, sid, f, np.c_[transform_points(se3_inverse(T), P), np.zeros(len(P))])
    return T_gt


@pytest.fixture(scope="module")
def short_catalog(tmp_path_factory):
    """Three short scanned sequences: two in test groups (dynamic, snowy_1), one in the pool."""
    root = tmp_path_factory.mktemp("kitti")
    rel_a = make_se3(euler_to_rotation(np.array([0.0, 0.0, 0.02])), np.array([0.8, 0.05, 0.0]))
    rel_b = make_se3(euler_to_rotation(np.array([0.0, 0.0, -0.01])), np.array([0.6, -0.02, 0.01]))
    _write_scanned_sequence(root, "a", 4, rel_a, 0)
    _write_scanned_sequence(root, "b", 4, rel_b, 1)
    _write_scanned_sequence(root, "p", 3, rel_a, 2)
    rows = [
        sequence_row_from_disk(root, "a", split="test", group="dynamic"),
        sequence_row_from_disk(root, "b", split="test", group="snowy_1", weather="snow", domain="snowy"),
        sequence_row_from_disk(root, "p", split="pool"),
    ]
    path = write_catalog(make_catalog(rows), root / "catalog.parquet")
    return root, path


def _cfg(tmp_path, *extra):
    return load_config(None, [f"storage.root={tmp_path / 'root'}", "evaluation.parallel=local", *extra])


def test_baseline_json_schema_and_pose_file_roundtrip(short_catalog, tmp_path):
    root, catalog = short_catalog
    cfg = _cfg(tmp_path)
    res = evaluate_baseline(cfg, "icp-po2pl", catalog, split="test", out_dir=tmp_path / "out")
    # only the test split, grouped
    assert set(res["sequences"]) == {"a", "b"}
    assert set(res["groups"]) == {"dynamic", "snowy_1"}
    assert res["groups"]["dynamic"]["sequences"] == ["a"] and res["n_failed"] == 0
    for sid, s in res["sequences"].items():
        assert s["t_rel"] is None and s["r_rel"] is None and s["n_segments"] == 0  # < 100 m
        assert s["n_pairs"] == 3
        assert s["rpe_t"] < 0.02 and s["rpe_r"] < 0.05
        # The written file is in the camera frame of the ground truth; read back it is the prediction.
        seq = KittiSequence(root, sid)
        T_pred = run_baseline_sequence("icp-po2pl", baseline_params("icp-po2pl", cfg.baselines), root, sid)
        T_back = cam_to_lidar(load_poses_file(s["pose_file"]), seq.Tr)
        np.testing.assert_allclose(T_back, T_pred, atol=1e-7)
        np.testing.assert_allclose(load_poses_file(s["gt_pose_file"]), seq.poses_cam[seq.scan_frames], atol=1e-8)
        assert not np.allclose(load_poses_file(s["pose_file"]), T_pred, atol=1e-3)  # really converted by Tr
    # Avg row = mean of the group values
    g = res["groups"]
    assert res["avg"]["rpe_t"] == pytest.approx(0.5 * (g["dynamic"]["rpe_t"] + g["snowy_1"]["rpe_t"]))
    assert res["avg"]["t_rel"] is None
    # JSON on disk is strict JSON (null, not NaN) and equals the returned result
    on_disk = json.loads((tmp_path / "out" / "evaluation.json").read_text())
    assert on_disk["groups"] == res["groups"] and on_disk["sequences"] == res["sequences"]
    assert on_disk["units"]["r_rel"] == "deg/100m"
    assert [p.endswith(".png") for p in res["plots"]] == [True, True]
    for p in res["plots"]:
        assert open(p, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    table = render_table(res)
    for word in ("group dynamic", "group snowy_1", "Avg", "RPE_t[m]", "[dynamic]"):
        assert word in table


def test_drift_on_a_scan_subset_from_pose_files(tmp_path):
    """Poses for 1400 frames, scans for frames 100..1299 only: evaluated on the scan frames."""
    root = tmp_path / "kitti"
    n, step = 1400, 0.5  # 700 m of poses
    T_gt = integrate_relative(np.tile(make_se3(euler_to_rotation(np.array([0, 0, 0.0002])), np.array([step, 0, 0])),
                                      (n - 1, 1, 1)))
    write_sequence_meta(root, "long", T_gt, Tr=TR)
    tiny = np.zeros((4, 4), dtype=np.float32) + 1.0
    frames = np.arange(100, 1300)
    for f in frames:
        write_scan(root, "long", int(f), tiny)
    write_sequence_meta(root, "short", T_gt[:30], Tr=TR)
    for f in range(30):
        write_scan(root, "short", f, tiny)
    catalog = write_catalog(make_catalog([sequence_row_from_disk(root, "long", split="test", group="g1"),
                                          sequence_row_from_disk(root, "short", split="test", group="g2")]),
                            root / "catalog.parquet")
    # Prediction: the GT of the scan frames, re-based at the first scan, positions scaled by 1.02.
    pred_dir = tmp_path / "pred"
    T_sub = se3_inverse(T_gt[frames[0]]) @ T_gt[frames]
    T_sub[:, :3, 3] *= 1.02
    write_kitti_poses(pred_dir / "long.txt", T_sub, TR)
    T_short = se3_inverse(T_gt[0]) @ T_gt[:30]
    T_short[:, :3, 3] *= 1.02
    write_kitti_poses(pred_dir / "short.txt", T_short, TR)
    cfg = _cfg(tmp_path)
    res = evaluate_predictor(cfg, files_predictor(cfg, pred_dir), catalog, "test", poses_dir=tmp_path / "poses")
    s = res["sequences"]["long"]
    assert s["n_scans"] == 1200 and s["first_frame"] == 100 and s["n_pairs"] == 1199
    assert s["length_m"] == pytest.approx(1199 * step, rel=1e-9)
    # Scaling a trajectory by 1.02 gives t_rel of 2 % (segments are len..len+step long; their chord is ≥ 99.7 % of the arc on this gentle curve).
    assert 1.98 < s["t_rel"] < 2.0 * (1 + step / 100) + 1e-6
    assert s["r_rel"] == pytest.approx(0.0, abs=1e-4)
    assert s["rpe_t"] == pytest.approx(0.02 * step, rel=1e-6)
    assert res["groups"]["g1"]["t_rel"] == pytest.approx(s["t_rel"])
    assert res["groups"]["g2"]["t_rel"] is None and res["groups"]["g2"]["rpe_t"] == pytest.approx(0.01, rel=1e-6)
    assert res["avg"]["t_rel"] == pytest.approx(s["t_rel"])  # only g1 has segments
    # files predictor re-reads what evaluate wrote: the written pose files reproduce the same figures
    res2 = evaluate_predictor(cfg, files_predictor(cfg, tmp_path / "poses"), catalog, "test",
                              poses_dir=tmp_path / "poses2")
    assert res2["sequences"]["long"]["t_rel"] == pytest.approx(s["t_rel"], rel=1e-8)
    # a prediction with the wrong number of poses: quarantined (reported), or raised when strict
    write_kitti_poses(pred_dir / "short.txt", T_short[:-1], TR)
    bad = evaluate_predictor(cfg, files_predictor(cfg, pred_dir), catalog, "test", poses_dir=tmp_path / "p3")
    assert bad["n_failed"] == 1 and "expected (30, 4, 4)" in bad["sequences"]["short"]["error"]
    assert bad["groups"]["g2"]["n_sequences"] == 0 and bad["groups"]["g2"]["rpe_t"] is None
    assert "FAILED" in render_table(bad)
    with pytest.raises(DataError, match="sequence short: prediction has shape"):
        evaluate_predictor(_cfg(tmp_path, "data.strict=true"), files_predictor(cfg, pred_dir), catalog, "test",
                           poses_dir=tmp_path / "p4")


def test_plot_from_poses_mapping(tmp_path):
    T = integrate_relative(np.tile(make_se3(np.eye(3), np.array([1.0, 0.0, 0.0])), (9, 1, 1)))
    paths = plot_trajectories({"x/1": (T, T)}, tmp_path)
    assert [p.name for p in paths] == ["x_1.png"] and paths[0].stat().st_size > 1000


@pytest.mark.ray
def test_ray_tasks_match_in_process(short_catalog, tmp_path, ray_local):
    root, catalog = short_catalog
    local = evaluate_baseline(_cfg(tmp_path), "vgicp", catalog, None, poses_dir=tmp_path / "l")
    remote = evaluate_baseline(_cfg(tmp_path, "evaluation.parallel=ray"), "vgicp", catalog, None,
                               poses_dir=tmp_path / "r")
    assert set(remote["sequences"]) == {"a", "b", "p"}  # no split: every sequence
    assert set(remote["groups"]) == {"dynamic", "snowy_1", "pool"}
    for sid in local["sequences"]:
        assert remote["sequences"][sid]["rpe_t"] == pytest.approx(local["sequences"][sid]["rpe_t"], rel=1e-9)
    assert remote["avg"]["t_rel"] is None and local["avg"]["t_rel"] is None
    assert remote["avg"]["rpe_t"] == pytest.approx(local["avg"]["rpe_t"], rel=1e-9)
    assert remote["avg"]["rpe_r"] == pytest.approx(local["avg"]["rpe_r"], rel=1e-9)


def test_cli_baseline_and_unknown_method(short_catalog, tmp_path):
    root, catalog = short_catalog
    out = tmp_path / "res" / "po2po.json"
    cmd = [sys.executable, "-m", "activelo_dist", "baseline", "--method", "icp-po2po", "--catalog", str(catalog),
           "--split", "test", "--out", str(out), "--set", f"storage.root={tmp_path}", "--set",
           "evaluation.parallel=local", "--set", "evaluation.plots=false"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "group dynamic" in done.stdout and "Avg" in done.stdout
    res = json.loads(out.read_text())
    assert res["method"] == "icp-po2po" and set(res["sequences"]) == {"a", "b"}
    assert (tmp_path / "res" / "po2po_poses" / "a.txt").is_file()
    assert (tmp_path / "res" / "po2po_poses" / "gt" / "b.txt").is_file()
    bad = subprocess.run(cmd[:4] + ["--method", "loam", "--catalog", str(catalog)], capture_output=True, text=True,
                         timeout=60)
    assert bad.returncode == 1 and "unknown baseline method 'loam'" in bad.stderr


def test_evaluate_checkpoint_writes_what_the_net_predicts(short_catalog, tmp_path):
    """An (untrained) net checkpoint: the written pose files read back are the net's prediction."""
    torch = pytest.importorskip("torch")
    infer = pytest.importorskip("activelo_dist.model.infer")
    from activelo_dist.model.net import OdometryNet
    from activelo_dist.pipeline.evaluate import evaluate_checkpoint

    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = OdometryNet(levels=2, feature_dim=8, min_level_points=16)
    pre = {"min_range_m": 1.0, "max_range_m": 40.0, "voxel_size_m": 0.5, "n_points": 128, "seed": 0}
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    torch.save({"model_state": net.state_dict(), "model_config": net.config(), "preprocess": pre}, ckpt / "model.pt")
    root, catalog = short_catalog
    cfg = _cfg(tmp_path, "evaluation.plots=false")
    res = evaluate_checkpoint(cfg, ckpt, catalog, split="test", out_dir=tmp_path / "ev")
    assert res["kind"] == "checkpoint" and res["method"] == "net:ckpt" and res["n_failed"] == 0
    assert (tmp_path / "ev" / "evaluation.json").is_file()
    model, meta = infer.load_checkpoint(ckpt)
    for sid, s in res["sequences"].items():
        assert s["n_pairs"] == 3 and s["rpe_t"] is not None and np.isfinite(s["rpe_t"])
        T_net = infer.predict_sequence(model, meta, root, sid, None)
        T_back = cam_to_lidar(load_poses_file(s["pose_file"]), KittiSequence(root, sid).Tr)
        np.testing.assert_allclose(T_back, T_net, atol=1e-6)


def _net_checkpoint(tmp_path, dense: bool):
    import torch

    from activelo_dist.model.net import OdometryNet

    torch.set_num_threads(1)
    torch.manual_seed(0)
    net = OdometryNet(levels=2, feature_dim=8, min_level_points=16)
    pre = {"min_range_m": 1.0, "max_range_m": 40.0, "voxel_size_m": 0.5, "n_points": 128, "seed": 0,
           "dense_max_points": 4096 if dense else 0}
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    torch.save({"model_state": net.state_dict(), "model_config": net.config(), "preprocess": pre}, ckpt / "model.pt")
    return ckpt


@pytest.mark.parametrize("dense", [True, False])
def test_lockstep_sequences_equal_one_at_a_time(short_catalog, tmp_path, dense):
    """Sequences of different lengths (4, 4, 3 scans) predicted in lockstep: every pose equals, bit
    for bit, the one-sequence prediction (constant-velocity init, so pairs chain within a sequence)."""
    pytest.importorskip("torch")
    from activelo_dist.model.infer import load_checkpoint, predict_sequence, predict_sequences

    root, _ = short_catalog
    model, meta = load_checkpoint(_net_checkpoint(tmp_path, dense))
    ids = ["a", "p", "b"]
    together = predict_sequences(model, meta, [(str(root), s) for s in ids])
    for sid, T in zip(ids, together, strict=True):
        alone = predict_sequence(model, meta, root, sid, None)
        assert T.shape == alone.shape and np.array_equal(T, alone), sid
    assert not np.allclose(together[0][1], np.eye(4))  # a real prediction, not the identity


def test_lockstep_groups_balance_and_cap():
    from activelo_dist.pipeline.evaluate import lockstep_groups

    jobs = [{"row": {"n_scans": n}} for n in (100, 10, 90, 20, 50, 50, 5)]
    g = lockstep_groups(jobs, 2, 16)
    assert sorted(i for grp in g for i in grp) == list(range(7)) and len(g) == 2
    loads = [sum(jobs[i]["row"]["n_scans"] for i in grp) for grp in g]
    assert max(loads) - min(loads) <= 10, loads
    assert all(grp == sorted(grp) for grp in g)
    assert all(len(grp) <= 3 for grp in lockstep_groups(jobs, 1, 3))  # the cap makes 3 groups
    assert lockstep_groups(jobs, 1, 1) == [[i] for i in range(7)]
    assert lockstep_groups([], 2, 16) == []


def test_lockstep_group_reports_a_bad_sequence_and_evaluates_the_rest(short_catalog, tmp_path):
    """One sequence of the group has lost a scan's pose: its row fails with its reason, the others
    are predicted together and evaluated as usual."""
    pytest.importorskip("torch")
    import shutil

    from activelo_dist.pipeline.evaluate import evaluate_checkpoint

    root, catalog = short_catalog
    broken = tmp_path / "kitti"
    shutil.copytree(root, broken)
    poses = broken / "poses" / "b.txt"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:2]))  # 2 poses for 4 scans
    from activelo_dist.data.catalog import make_catalog, sequence_row_from_disk, write_catalog

    rows = [sequence_row_from_disk(broken, "a", split="test", group="dynamic"),
            sequence_row_from_disk(broken, "p", split="test", group="dynamic")]
    rows.append({**rows[0], "sequence_id": "b", "group": "snowy_1"})
    cat = write_catalog(make_catalog(rows), broken / "catalog.parquet")
    cfg = _cfg(tmp_path, "evaluation.plots=false")
    res = evaluate_checkpoint(cfg, _net_checkpoint(tmp_path, True), cat, split="test", out_dir=tmp_path / "ev")
    assert res["n_failed"] == 1
    assert res["sequences"]["b"]["error"] and "pose" in res["sequences"]["b"]["error"]
    for sid in ("a", "p"):
        assert res["sequences"][sid]["error"] is None and np.isfinite(res["sequences"][sid]["rpe_t"])
