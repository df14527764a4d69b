"""Pools without ground-truth poses: catalog, validation, ITSS trajectory source, AIS scores (only
the oracle reads the pool's ground truth)."""

import json
import shutil

import numpy as np
import pytest
import torch
from helpers import write_fake_sequence

from activelo_dist.config import load_config
from activelo_dist.data.catalog import build_catalog, make_catalog, summarize_catalog, write_catalog
from activelo_dist.data.features_io import FeatureParams, sequence_features
from activelo_dist.data.validate import check_sequence, quarantine
from activelo_dist.errors import DataError

N = 6


def _pool(root, ids, drop_poses=()):
    for i, sid in enumerate(ids):
        write_fake_sequence(root, sid, n_frames=N, n_points=300, seed=i)
    for sid in drop_poses:
        (root / "poses" / f"{sid}.txt").unlink()
    return root


def test_catalog_keeps_poseless_sequences(tmp_path):
    _pool(tmp_path, ["a", "b", "c"], drop_poses=["b"])
    est = tmp_path / "poses_est" / "kiss-icp"
    est.mkdir(parents=True)
    shutil.copy(tmp_path / "poses" / "a.txt", est / "c.txt")
    (tmp_path / "poses" / "c.txt").unlink()
    t = build_catalog(tmp_path)
    rows = {r["sequence_id"]: r for r in t.to_pylist()}
    assert set(rows) == {"a", "b", "c"}
    assert rows["a"]["pose_source"] == "gt" and rows["a"]["length_m"] == pytest.approx(N - 1)
    assert rows["b"]["pose_source"] == "none" and rows["b"]["length_m"] is None
    assert rows["b"]["n_frames"] == N and rows["b"]["n_scans"] == N  # frames from times.txt
    assert rows["c"]["pose_source"] == "estimated:kiss-icp" and rows["c"]["length_m"] == pytest.approx(N - 1)
    text = summarize_catalog(t)
    assert "0.01 km" in text.splitlines()[0]  # a + c; the null length counts as 0
    line_b = next(line for line in text.splitlines() if line.startswith("b "))
    assert line_b.rstrip().endswith("-")
    write_catalog(t, tmp_path / "cat.parquet")  # nulls in length_m survive validation


def test_bad_pose_source_value_is_one_line(tmp_path):
    _pool(tmp_path, ["a"])
    with pytest.raises(DataError, match=r"pose_source 'ground' is not one of"):
        make_catalog([{"sequence_id": "a", "root": str(tmp_path), "n_frames": N, "n_scans": N, "length_m": 1.0,
                       "pose_source": "ground"}])


def test_validation_needs_poses_only_in_the_test_split(tmp_path):
    _pool(tmp_path, ["p", "t", "ok"], drop_poses=["p", "t"])
    cat = build_catalog(tmp_path)
    split = [{"p": "pool", "t": "test", "ok": "test"}[s] for s in cat.column("sequence_id").to_pylist()]
    cat = cat.set_column(cat.column_names.index("split"), "split", [split])
    good, report = quarantine(cat, strict=False, check_scans="all")
    assert sorted(good.column("sequence_id").to_pylist()) == ["ok", "p"]
    assert [r["sequence_id"] for r in report] == ["t"]
    assert report[0]["reasons"] == [f"{tmp_path / 'poses' / 't.txt'}: pose file missing for sequence t "
                                    "(a test sequence needs ground-truth poses)"]
    # without poses the times are checked against the scans instead
    (tmp_path / "sequences" / "p" / "times.txt").write_text("0.0\n0.1\n")
    rep = check_sequence(tmp_path, "p", need_poses=False)
    assert any("frame 5 has no timestamp" in x for x in rep.problems), rep.problems


def test_itss_features_use_gt_else_the_estimate_and_say_which(tmp_path):
    _pool(tmp_path, ["g", "e"])
    p = FeatureParams(resample_step_m=0.5, window_m=2.0, nms_radius_m=1.0)
    with_gt = sequence_features(tmp_path, "e", p)
    est = tmp_path / "poses_est" / "kiss-icp"
    est.mkdir(parents=True)
    shutil.move(tmp_path / "poses" / "e.txt", est / "e.txt")  # the same trajectory, now as an estimate
    got = sequence_features(tmp_path, "e", p)
    assert got["trajectory_source"] == "estimated:kiss-icp" and with_gt["trajectory_source"] == "gt"
    for k in ("s_o", "length_m", "v_mean", "n_nodes", "n_outliers"):
        assert got[k] == with_gt[k], k
    assert sequence_features(tmp_path, "g", p)["trajectory_source"] == "gt"
    with pytest.raises(DataError, match=r"g\.txt"):  # 'estimated' only: g has none
        sequence_features(tmp_path, "g", FeatureParams(trajectory_source="estimated"))
    (est / "e.txt").unlink()
    with pytest.raises(DataError, match=r"no trajectory: neither .*e\.txt nor .*poses_est/<method>/e\.txt"):
        sequence_features(tmp_path, "e", p)
    assert FeatureParams().hash() != FeatureParams(trajectory_source="estimated").hash()


@pytest.mark.parametrize("pil_dense", [False, True])
def test_ais_scores_do_not_change_when_the_pool_pose_files_are_removed(tmp_path, pil_dense):
    """Catalog → driver validation → AIS scoring: the same scores with and without pose files; only
    the oracle (the ground-truth ranking) reads them."""
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.model.oracle import OracleScorer
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.job import prepare_catalog
    from activelo_dist.pipeline.scoring import scorer_kwargs
    from activelo_dist.pipeline.train import make_optimizer, save_checkpoint

    pool = _pool(tmp_path / "pool", ["s0", "s1", "s2"])
    torch.manual_seed(0)
    sets = ["preprocessing.n_points=128", "ais.n_augmentations=2", f"ais.pil_dense={str(pil_dense).lower()}"]
    cfg0 = load_config(None, [f"storage.root={tmp_path / 'r0'}", *sets])
    model = build_model(cfg0.model)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_checkpoint(ckpt, model, make_optimizer(model, 1e-3, (0.9, 0.99)), model_params(cfg0.model), {}, 1, [])

    def scores(run: str):
        cfg = load_config(None, [f"storage.root={tmp_path / run}", *sets])
        cat = write_catalog(build_catalog(pool), tmp_path / run / "catalog.parquet")
        used = prepare_catalog(cfg, cat)
        report = json.loads((tmp_path / run / "quarantine" / "report.json").read_text())
        rows = read_catalog(used).select(["root", "sequence_id"]).to_pydict()
        batch = {k: np.asarray(v) for k, v in rows.items()}
        kwargs = scorer_kwargs(cfg, str(ckpt), 1, 0)
        out = SequenceScorer(**kwargs)(batch)  # a fresh actor per call: nothing remembered
        return read_catalog(cat).column("pose_source").to_pylist(), report["n_quarantined"], out, batch, kwargs

    src_gt, nq_gt, with_poses, batch, kwargs = scores("r1")
    oracle = OracleScorer(**kwargs, max_pairs=2)(batch)
    assert np.all(np.isfinite(oracle["oracle_error"])) and np.all(oracle["n_pairs"] == 2)
    # the reducible error (distance to the loss's minimiser started at the truth) is measured on the same pairs
    assert np.all(np.isfinite(oracle["oracle_reducible_m"])) and np.all(oracle["oracle_reducible_m"] >= 0)
    for sid in ("s0", "s1", "s2"):
        (pool / "poses" / f"{sid}.txt").unlink()
    src_none, nq_none, without, _, _ = scores("r2")
    assert src_gt == ["gt"] * 3 and src_none == ["none"] * 3
    assert nq_gt == nq_none == 0  # nothing quarantined for want of poses
    assert list(without["n_pairs"]) == [N - 1] * 3
    assert set(without) == set(with_poses)
    for key in with_poses:
        assert np.array_equal(np.asarray(with_poses[key]), np.asarray(without[key])), key
    assert np.all(np.isfinite(np.asarray(without["srl"])))
    # the oracle is the one that needs them
    with pytest.raises(DataError, match="pose file missing"):
        OracleScorer(**kwargs, max_pairs=2)(batch)


def test_itss_without_any_trajectory_says_how_to_get_one(tmp_path):
    from activelo_dist.errors import SelectionError
    from activelo_dist.pipeline.itss import run_itss

    _pool(tmp_path / "pool", ["a", "b", "c"], drop_poses=["a", "b", "c"])
    cat = write_catalog(build_catalog(tmp_path / "pool"), tmp_path / "pool" / "catalog.parquet")
    cfg = load_config(None, [f"storage.root={tmp_path / 'root'}", "tracking.enabled=false", "itss.u=1"])
    with pytest.raises(SelectionError, match=r"every pool sequence was quarantined \(first: a: DataError: sequence a: "
                                             r"no trajectory: neither .*a\.txt nor .*poses_est/<method>/a\.txt exists "
                                             r"\(estimate one with 'activelo data trajectories"):
        run_itss(cfg, cat, 1, tmp_path / "out" / "selection.json", use_ray=False)
