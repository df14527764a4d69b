"""Large pools: a sharded catalog everywhere a catalog goes, and the 10³ version of
benchmarks/perf/pool_scale.py (the 10⁴/10⁵ figures in docs/cluster.md come from the same script)."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from activelo_dist.config import load_config
from activelo_dist.data.catalog import (
    build_catalog,
    catalog_files,
    read_catalog,
    write_catalog,
    write_catalog_shards,
)
from activelo_dist.data.synth.replicated import make_pool
from activelo_dist.errors import DataError

REPO = Path(__file__).resolve().parents[1]


def cli(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "activelo_dist", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


@pytest.fixture(scope="module")
def small_pool(tmp_path_factory):
    root = tmp_path_factory.mktemp("pool")
    make_pool(root, 10, n_scans=3, n_points=600)
    return root


def test_make_pool_is_a_kitti_pool_with_distinct_poses(small_pool):
    table = build_catalog(small_pool)
    assert table.num_rows == 10
    assert table.column("n_scans").to_pylist() == [3] * 10
    assert table.column("n_frames").to_pylist() == [3] * 10
    lengths = np.asarray(table.column("length_m").to_pylist())
    assert np.all(lengths > 0.5) and len(np.unique(lengths.round(6))) == 10  # perturbed: every sequence its own


def test_sharded_catalog_reads_like_one_file(small_pool, tmp_path):
    table = build_catalog(small_pool)
    one = write_catalog(table, tmp_path / "one.parquet")
    paths = write_catalog_shards(table, tmp_path / "shards", 3)
    assert [p.name for p in paths] == [f"part-{k:05d}.parquet" for k in range(4)]
    assert [pq.read_metadata(p).num_rows for p in paths] == [3, 3, 3, 1]
    assert read_catalog(tmp_path / "shards").equals(read_catalog(one))
    # a smaller rewrite leaves no stale shard behind
    write_catalog_shards(table, tmp_path / "shards", 5)
    assert len(catalog_files(tmp_path / "shards")) == 2
    assert read_catalog(tmp_path / "shards").equals(read_catalog(one))


def test_sharded_catalog_errors_name_the_folder_or_shard(small_pool, tmp_path):
    table = build_catalog(small_pool)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"empty: catalog folder holds no \*\.parquet shard"):
        read_catalog(tmp_path / "empty")
    dup = tmp_path / "dup"
    write_catalog(table.slice(0, 4), dup / "a.parquet")
    write_catalog(table.slice(3, 4), dup / "b.parquet")  # row 3 in both shards
    with pytest.raises(DataError, match=r"dup: duplicate sequence ids \['p0000003'\]"):
        read_catalog(dup)
    (dup / "b.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataError, match=r"b\.parquet: not a readable parquet catalog"):
        read_catalog(dup)


def test_every_command_accepts_a_sharded_catalog(small_pool, tmp_path):
    """data catalog/inspect, itss, baseline, evaluate through the CLI on a folder of shards;
    train (its pair list) and run (its pool lookup) through the functions those commands call."""
    shards = tmp_path / "catalog"
    r = cli("data", "catalog", str(small_pool), "--out", str(shards), "--shard-rows", "4")
    assert r.returncode == 0, r.stderr
    assert len(list(shards.glob("part-*.parquet"))) == 3 and "10 sequences" in r.stdout

    r = cli("data", "inspect", str(shards))
    assert r.returncode == 0, r.stderr
    assert "10 sequences, 30 poses, 30 scans" in r.stdout

    common = ["--set", f"storage.root={tmp_path / 'root'}", "--set", "tracking.enabled=false"]
    r = cli("itss", "--catalog", str(shards), "--u", "3", "--out", str(tmp_path / "sel.json"), "--local", *common)
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "sel.json").read_text())["selected"]) == 3

    ev = [*common, "--set", "evaluation.parallel=local", "--set", "evaluation.plots=false", "--split", "pool"]
    r = cli("baseline", "--method", "icp-po2po", "--catalog", str(shards), "--out", str(tmp_path / "b.json"), *ev)
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "b.json").read_text())["sequences"]) == 10

    import torch

    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.pipeline.train import save_checkpoint

    cfg = load_config(None, ["preprocessing.n_points=64"])
    torch.manual_seed(0)
    model = build_model(cfg.model)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_checkpoint(ckpt, model, torch.optim.Adam(model.parameters()), model_params(cfg.model), {}, 0, [])
    r = cli("evaluate", "--checkpoint", str(ckpt), "--catalog", str(shards), "--out", str(tmp_path / "e.json"), *ev)
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "e.json").read_text())["sequences"]) == 10

    from activelo_dist.model.pairs import training_pairs
    from activelo_dist.pipeline.job import ensure_pool

    single = write_catalog(read_catalog(shards), tmp_path / "one.parquet")
    assert training_pairs(shards, ["p0000001", "p0000007"]) == training_pairs(single, ["p0000001", "p0000007"])
    run_cfg = load_config(None, [f"storage.root={tmp_path / 'root'}", f"data.catalog={shards}", "data.synth_preset="])
    assert ensure_pool(run_cfg) == shards  # found, not regenerated


@pytest.mark.slow  # end to end: the whole benchmark script over 1000 sequences (~95 s, a sixth of the fast tier)
@pytest.mark.ray
def test_pool_scale_benchmark_1e3(tmp_path):
    """The benchmark at N = 10³: every stage runs on the real path and the driver's bookkeeping
    does not grow with the pool (state file, MLflow rows, per-sequence driver time)."""
    work = tmp_path / "work"
    cmd = [sys.executable, str(REPO / "benchmarks" / "perf" / "pool_scale.py"), "--sizes", "1000", "--work", str(work),
           "--shard-rows", "300", "--keep", "--set", "ais.num_actors=2", "--set", "ais.max_pairs_per_sequence=1",
           "--set", "ais.n_augmentations=2", "--set", "preprocessing.n_points=128"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert done.returncode == 0, done.stderr[-3000:]
    res = json.loads(done.stdout.strip().splitlines()[-1])
    for stage in ("catalog", "features", "selection", "scoring", "round"):
        assert res[f"{stage}_1e3_seq_per_s"] > 0 and res[f"{stage}_1e3_driver_peak_rss_mb"] > 0, stage
    n = work / "n1000"
    assert len(list((n / "pool" / "catalog").glob("part-*.parquet"))) == 4  # the stages read the shards
    assert pq.read_metadata(n / "itss" / "features.parquet").num_rows == 1000
    scores = pq.read_table(n / "scores_round00.parquet")
    assert scores.num_rows == 1000 and np.all(np.asarray(scores.column("n_pairs")) == 1)
    # the round adds h = 5 to u = 6; the state holds the selection, not the pool
    state = json.loads((n / "root" / "runs" / "scale" / "activelo-s0" / "state.json").read_text())
    assert len(state["selected"]) == 11
    assert res["round_1e3_state_kb"] < 16
    # MLflow rows of the loop run: a handful, not one per sequence
    db = sqlite3.connect(n / "root" / "mlflow.db")
    run_id = state["mlflow_run_id"]
    n_metrics = db.execute("SELECT COUNT(*) FROM metrics WHERE run_uuid = ?", (run_id,)).fetchone()[0]
    assert 0 < n_metrics < 50
    # (no timing asserts: on this shared 2-core machine they measure the neighbours' load; the
    # figures are the benchmark's, in docs/cluster.md)


def test_batches_hold_many_tiny_sequences_and_one_long_one():
    """One sequence per Ray Data batch cost more bookkeeping than a tiny sequence's work."""
    from activelo_dist.data.catalog import make_catalog
    from activelo_dist.pipeline.features import rows_per_batch

    def cat(n_scans):
        return make_catalog([dict(sequence_id=f"s{i}", root="/r", n_frames=n_scans, n_scans=n_scans, length_m=1.0)
                             for i in range(4)])

    assert rows_per_batch(cat(3)) == 32  # 2 pairs each: 64 pairs a batch
    assert rows_per_batch(cat(3), pairs_per_batch=16) == 8  # the scoring job's target
    assert rows_per_batch(cat(1000)) == 1
    assert rows_per_batch(cat(1000), max_pairs=1) == 64
    assert rows_per_batch(cat(3), frame_stride=2) == 64  # 1.5 scans on the chain: at least 1 pair


@pytest.mark.ray
def test_distributed_quarantine_matches_in_process(tmp_path, ray_local):
    from activelo_dist.data.validate import quarantine
    from activelo_dist.pipeline.validate_job import quarantine_pool

    make_pool(tmp_path, 12, n_scans=3, n_points=300)
    catalog = build_catalog(tmp_path)  # then two sequences go bad on disk
    scan = tmp_path / "sequences" / "p0000004" / "velodyne" / "000001.bin"
    scan.unlink()
    scan.write_bytes(b"\0" * 10)  # truncated (not a multiple of 16 bytes)
    (tmp_path / "sequences" / "p0000009" / "calib.txt").unlink()
    good_local, report_local = quarantine(catalog, strict=False)
    good_ray, report_ray = quarantine_pool(catalog, strict=False, use_ray=True)
    assert [r["sequence_id"] for r in report_ray] == ["p0000004", "p0000009"]
    assert report_ray == report_local
    assert good_ray.equals(good_local) and good_ray.num_rows == 10
    with pytest.raises(DataError, match=r"sequence p0000004 .*not usable: .*000001\.bin: size 10 bytes"):
        quarantine_pool(catalog, strict=True, use_ray=True)


def test_scoring_work_benchmark_measures_cold_and_warm_cache(tmp_path):
    """benchmarks/perf/scoring_work.py, small: the cold pass (preprocessing + cache writes) costs more
    than the warm one (cache reads), both are real CPU figures, and the cache it wrote is gone."""
    out = subprocess.run([sys.executable, "benchmarks/perf/scoring_work.py", "--work", str(tmp_path / "w"), "--batches", "2",
                          "--set", "ais.batch_size=4"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert Path(res["package"]).name == "activelo_dist"  # the package it imported (for side-by-side runs)
    assert res["run"]["package"] == res["package"] and res["run"]["cpu_s"] > 0  # the harness stamp
    assert res["cold_ms_per_seq"] > res["warm_ms_per_seq"] > 0
    assert res["cache_kb_per_seq"] > 1
    assert not (tmp_path / "w" / "scoring_work_cache").exists()
