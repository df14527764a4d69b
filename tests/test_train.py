"""Training on Ray Train: checkpoints, continuation across rounds, resume, DDP, MLflow, CLI."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from pydantic import ValidationError

from activelo_dist.config import load_config
from activelo_dist.core.se3 import euler_to_rotation, make_se3, se3_inverse, transform_points
from activelo_dist.data.catalog import make_catalog, sequence_row_from_disk, write_catalog
from activelo_dist.data.kitti import write_scan, write_sequence_meta
from activelo_dist.errors import DataError
from activelo_dist.model.infer import load_checkpoint, predict_pairs, read_checkpoint
from activelo_dist.pipeline.train import lr_for_epoch

pytestmark = pytest.mark.ray

N_FRAMES = 9  # 8 pairs per sequence; 18 scans > 16, so the cache is warmed by Ray Data tasks


def _room(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = n // 4
    floor = np.c_[rng.uniform(-20, 20, (k, 2)), np.full(k, -1.7)]
    walls = [np.c_[np.full(k, 15.0), rng.uniform(-20, 20, k), rng.uniform(-1.7, 4, k)],
             np.c_[rng.uniform(-20, 20, k), np.full(k, 12.0), rng.uniform(-1.7, 4, k)],
             np.c_[rng.uniform(-20, 20, k), np.full(k, -10.0), rng.uniform(-1.7, 4, k)]]
    return np.vstack([floor, *walls])


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    root = tmp_path_factory.mktemp("pool")
    world = _room(12000, 0)
    rows = []
    for s, sid in enumerate(("a", "b")):
        step = make_se3(euler_to_rotation([0.0, 0.0, 0.01 * (s + 1)]), [0.5, 0.05, 0.0])
        poses = [np.eye(4)]
        for _ in range(N_FRAMES - 1):
            poses.append(poses[-1] @ step)
        write_sequence_meta(root, sid, np.stack(poses))
        rng = np.random.default_rng(s)
        for f, P in enumerate(poses):
            pts = transform_points(se3_inverse(P), world[rng.choice(len(world), 4000, replace=False)])
            write_scan(root, sid, f, np.c_[pts, np.zeros(len(pts))].astype(np.float32))
        rows.append(sequence_row_from_disk(root, sid))
    catalog = root / "catalog.parquet"
    write_catalog(make_catalog(rows), catalog)
    return root, catalog


def _cfg(tmp_path, *extra):
    return load_config(None, [
        f"storage.root={tmp_path / 'runs'}", "preprocessing.n_points=128", "preprocessing.voxel_size_m=0.5",
        "model.levels=2", "model.feature_dim=8", "model.min_level_points=16", "train.batch_size=4",
        "train.lr_drop_epoch=2", "tracking.experiment=t", *extra,
    ])


def test_lr_schedule_counts_global_epochs():
    assert [lr_for_epoch(e, 1e-3, 1e-4, 15) for e in (0, 14, 15, 40)] == [1e-3, 1e-3, 1e-4, 1e-4]


def test_train_continue_and_mlflow(ray_local, pool, tmp_path):
    from mlflow.tracking import MlflowClient

    from activelo_dist.pipeline.train import train_model

    _, catalog = pool
    cfg = _cfg(tmp_path)
    r1 = train_model(cfg, catalog, ["a", "b"], epochs=2, init_checkpoint=None, run_name="r0")
    assert r1.global_epoch == 2 and r1.pairs == 16 and len(r1.history) == 2
    assert [h["lr"] for h in r1.history] == [1e-3, 1e-3]
    assert all(np.isfinite(h["loss"]) and h["pairs"] == 16 for h in r1.history) and np.isfinite(r1.loss)
    assert r1.checkpoint.startswith(str(tmp_path / "runs" / "ray_results" / "r0"))
    ck1 = read_checkpoint(r1.checkpoint)
    assert {"model_state", "model_config", "preprocess", "optimizer_state", "global_epoch"} <= set(ck1)
    assert ck1["preprocess"]["n_points"] == 128 and ck1["model_config"]["levels"] == 2
    # Scans were preprocessed once into the shared cache under the storage root.
    assert len(list((tmp_path / "runs" / "cache").rglob("*.scan"))) == 2 * N_FRAMES

    # Next round: continue weights, optimizer and the global epoch (lr drops at global epoch 2).
    r2 = train_model(cfg, catalog, ["a"], epochs=1, init_checkpoint=r1.checkpoint, run_name="r1",
                     mlflow_run_id=r1.mlflow_run_id)
    assert r2.global_epoch == 3 and r2.pairs == 8
    assert [h["lr"] for h in r2.history] == [1e-4] and [h["global_epoch"] for h in r2.history] == [3]
    ck2 = read_checkpoint(r2.checkpoint)
    steps = [int(v["step"]) for v in ck2["optimizer_state"]["state"].values()]
    assert set(steps) == {2 * 4 + 2}  # 2 epochs x 4 batches, then 1 epoch x 2 batches: Adam went on
    assert any(not torch.equal(ck1["model_state"][k], ck2["model_state"][k]) for k in ck1["model_state"])

    # One MLflow run, a step per global epoch.
    hist = MlflowClient(tracking_uri=cfg.mlflow_uri()).get_metric_history(r1.mlflow_run_id, "train/loss")
    assert sorted(m.step for m in hist) == [1, 2, 3]
    assert [m.value for m in sorted(hist, key=lambda m: m.step)] == pytest.approx([h["loss"] for h in r1.history + r2.history])

    model, meta = load_checkpoint(r2.checkpoint)
    T = predict_pairs(model, np.random.default_rng(0).normal(0, 5, (1, 128, 3)), np.random.default_rng(1).normal(0, 5, (1, 128, 3)))
    np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0, atol=1e-9)


@pytest.mark.slow
def test_same_run_name_resumes(ray_local, pool, tmp_path):
    """A rerun with the same name restores that run's latest checkpoint and, already at its
    target epoch, trains nothing (the job-restart path of the active loop); ~25 s, so slow."""
    from activelo_dist.pipeline.train import train_model

    _, catalog = pool
    cfg = _cfg(tmp_path, "tracking.enabled=false")
    r1 = train_model(cfg, catalog, ["a"], epochs=1, init_checkpoint=None, run_name="once")
    r2 = train_model(cfg, catalog, ["a"], epochs=1, init_checkpoint=None, run_name="once")
    assert r1.global_epoch == r2.global_epoch == 1 and r2.history[-1]["global_epoch"] == 1
    a, b = read_checkpoint(r1.checkpoint), read_checkpoint(r2.checkpoint)
    assert all(torch.equal(a["model_state"][k], b["model_state"][k]) for k in a["model_state"])


@pytest.mark.slow
def test_two_workers_ddp(ray_local, pool, tmp_path):
    """Two DDP workers (gloo) on the 2-CPU test cluster; ~25 s, so marked slow."""
    from activelo_dist.pipeline.train import train_model

    _, catalog = pool
    cfg = _cfg(tmp_path, "train.num_workers=2", "train.cpus_per_worker=0.5", "tracking.enabled=false")
    res = train_model(cfg, catalog, ["a", "b"], epochs=1, init_checkpoint=None, run_name="ddp")
    assert res.global_epoch == 1 and res.mlflow_run_id is None
    h = res.history[0]
    assert h["pairs"] == 16  # both shards together (8 + 8)
    assert np.isfinite(h["loss"]) and h["maxrss_mb"] > 0


def test_cli_train_prints_the_checkpoint(ray_local, pool, tmp_path):
    from typer.testing import CliRunner

    from activelo_dist.cli import app

    _, catalog = pool
    sets = [f"storage.root={tmp_path / 'runs'}", "preprocessing.n_points=128", "model.levels=2", "model.feature_dim=8",
            "model.min_level_points=16", "tracking.enabled=false"]
    args = ["train", "--catalog", str(catalog), "--sequences", "b", "--epochs", "1"]
    for s in sets:
        args += ["--set", s]
    out = CliRunner().invoke(app, args)
    assert out.exit_code == 0, out.output
    # Ray's worker logs share stdout: find the command's summary and the checkpoint path it prints.
    assert "trained 1 sequences (8 pairs) to global epoch 1" in out.output, out.output[-2000:]
    paths = re.findall(r"^(/\S+/ray_results/train-\S+/checkpoint_\S+)$", out.output, flags=re.M)
    assert paths, out.output[-2000:]
    assert read_checkpoint(paths[-1])["global_epoch"] == 1
    bad = CliRunner().invoke(app, ["train", "--catalog", str(catalog), "--sequences", "zz", "--epochs", "1",
                                   "--set", f"storage.root={tmp_path / 'runs'}"])
    assert bad.exit_code != 0 and "zz" in str(bad.exception)


def test_worker_config_is_typed_and_rejects_unknown_keys(tmp_path):
    from activelo_dist.config import load_config
    from activelo_dist.pipeline.train import WorkerConfig, loop_config

    cfg = load_config([], [f"storage.root={tmp_path}", "train.seed=7"])
    wc = loop_config(cfg, 3, None, None)
    assert wc.train.seed == 7 and wc.target_epoch == 3 and wc.mlflow_uri is None
    assert WorkerConfig.model_validate(wc.model_dump()) == wc  # what Ray Train carries to the worker
    with pytest.raises(ValidationError, match="bath_size"):
        WorkerConfig.model_validate({**wc.model_dump(), "bath_size": 8})
    with pytest.raises(ValidationError, match="bath_size"):
        WorkerConfig.model_validate({**wc.model_dump(), "train": {**wc.train.model_dump(), "bath_size": 8}})


def test_epoch_statistics_combine_by_name_weighted_by_pairs():
    """DDP workers' epochs as one (what every rank computes from the gathered statistics): a
    metric is weighted by the pairs of the workers that report it, never matched by position."""
    from activelo_dist.pipeline.train import EpochStats, TrainResult, combine_epoch_stats

    a = EpochStats({"loss": 1.0, "t_err_m": 0.2}, pairs=3, epoch_s=2.0)
    b = EpochStats({"loss": 3.0, "weight_mean": 0.5}, pairs=1, epoch_s=4.0)
    e = combine_epoch_stats([a, b])
    assert e.pairs == 4 and e.epoch_s == pytest.approx(3.0)
    assert e.metrics == pytest.approx({"loss": 1.5, "t_err_m": 0.2, "weight_mean": 0.5})
    one = combine_epoch_stats([a])
    assert (one.pairs, one.epoch_s) == (3, 2.0) and one.metrics == pytest.approx(a.metrics)
    with pytest.raises(ValueError):
        combine_epoch_stats([])
    # the training result round-trips through the driver's shared JSON, and a wrong file is named
    r = TrainResult("ck", 3, 0.5, 16, 1.0, [{"global_epoch": 3, "loss": 0.5}], None, "r1")
    assert TrainResult.from_json(json.loads(json.dumps(r.to_json()))) == r
    with pytest.raises(DataError, match="x.json: not a training result"):
        TrainResult.from_json({"checkpoint": "ck"}, "x.json")
