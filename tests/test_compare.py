"""`activelo compare` against a real MLflow SQLite store filled through the driver's Tracker."""

import subprocess
import sys

import pytest

from activelo_dist.config import load_config
from activelo_dist.pipeline.compare import build_table, compare, load_runs
from activelo_dist.pipeline.driver import RunState
from activelo_dist.pipeline.tracking import Tracker


def _log_run(cfg, strategy, seed, points):
    st = RunState(strategy, seed, f"{strategy}-s{seed}")
    tr = Tracker(cfg, st, lambda: None)
    tr.start(strategy, seed)
    for step, (budget, t_dyn, t_snow) in enumerate(points):
        tr.log_round(step, {"budget_pct": budget, "dynamic/t_rel": t_dyn, "dynamic/r_rel": t_dyn / 2,
                            "snowy_1/t_rel": t_snow, "snowy_1/r_rel": t_snow / 2,
                            "avg/t_rel": (t_dyn + t_snow) / 2, "avg/r_rel": (t_dyn + t_snow) / 4,
                            "cost_sequence_epochs": 10 * (step + 1)})
    return st


@pytest.fixture()
def store(tmp_path):
    cfg = load_config(None, [f"storage.root={tmp_path}", "tracking.experiment=cmp"])
    _log_run(cfg, "activelo", 0, [(9, 4.0, 2.0), (23, 3.0, 1.0)])
    _log_run(cfg, "random", 0, [(9, 6.0, 3.0), (23, 4.0, 2.0)])
    _log_run(cfg, "random", 1, [(9, 8.0, 5.0), (23, 2.0, 4.0)])
    _log_run(cfg, "full", 0, [(100, 1.0, 0.5)])
    return cfg


def test_table_from_mlflow(store, tmp_path):
    runs = load_runs(store.mlflow_uri(), "cmp")
    assert sorted((r["strategy"], r["seed"]) for r in runs) == [("activelo", 0), ("full", 0), ("random", 0), ("random", 1)]
    t = build_table(runs)
    assert t["columns"] == ["dynamic/t_rel", "dynamic/r_rel", "snowy_1/t_rel", "snowy_1/r_rel", "avg/t_rel", "avg/r_rel"]
    m, sd, n = t["table"][9]["random"]["dynamic/t_rel"]
    assert (m, sd, n) == (7.0, 1.0, 2)
    assert t["table"][100]["full"]["avg/t_rel"][0] == pytest.approx(0.75)
    res = compare(store.mlflow_uri(), "cmp", tmp_path / "out")
    md = (tmp_path / "out" / "table.md").read_text()
    assert "| 9% | ActiveLO | **4.00** |" in md
    assert "7.00 ± 1.00" in md
    # at 23 % random seed 1 has dynamic t_rel 2.0 but the mean 3.0 ties ActiveLO: both bold
    assert "| 23% | ActiveLO | **3.00** |" in md
    for p in res["plots"]:
        assert (tmp_path / "out" / p.split("/")[-1]).stat().st_size > 1000


def test_compare_cli_and_missing_experiment(store, tmp_path):
    root = store.storage.root
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "compare", "--experiment", "cmp", "--out",
                        str(tmp_path / "o"), "--set", f"storage.root={root}"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "ActiveLO" in r.stdout and (tmp_path / "o" / "drift_vs_budget.png").is_file()
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "compare", "--experiment", "nope", "--out",
                        str(tmp_path / "o"), "--set", f"storage.root={root}"], capture_output=True, text=True)
    assert r.returncode == 1 and "no experiment 'nope'" in r.stderr


def test_paired_differences_and_their_interval(store):
    from activelo_dist.pipeline.compare import paired_difference, paired_differences

    cfg = store
    _log_run(cfg, "activelo", 1, [(9, 5.0, 2.0), (23, 2.0, 2.0)])
    runs = load_runs(cfg.mlflow_uri(), "cmp")
    # seed 0: activelo avg 3.0 vs random 4.5; seed 1: 3.5 vs 6.5 -> differences -1.5, -3.0
    d = paired_difference(runs, "activelo", "random", 9, 9, "avg/t_rel")
    assert d["seeds"] == [0, 1] and d["diffs"] == pytest.approx([-1.5, -3.0])
    assert d["mean"] == pytest.approx(-2.25)
    half = 12.706204736 * 1.0606601717798212 / 2 ** 0.5  # t(0.975, 1) * sd / sqrt(n)
    assert d["ci95"] == pytest.approx([-2.25 - half, -2.25 + half])
    assert d["verdict"] == "undecided"  # two seeds: the interval spans 0
    t = build_table(runs)
    names = {(x["a"], x["b"], x["budget_a"], x["budget_b"]) for x in paired_differences(runs, t)}
    assert ("activelo", "random", 9, 9) in names and ("activelo", "full", 23, 100) in names


def test_verdict_when_the_interval_excludes_zero(store):
    from activelo_dist.pipeline.compare import paired_difference

    _log_run(store, "activelo", 1, [(9, 4.0, 3.0), (23, 2.0, 2.0)])
    _log_run(store, "activelo", 2, [(9, 2.0, 3.0), (23, 2.0, 2.0)])
    _log_run(store, "random", 2, [(9, 6.0, 4.0), (23, 2.0, 2.0)])
    runs = load_runs(store.mlflow_uri(), "cmp")
    # seed 0: 3.0 - 4.5 = -1.5; seed 1: 3.5 - 6.5 = -3.0; seed 2: 2.5 - 5.0 = -2.5
    d = paired_difference(runs, "activelo", "random", 9, 9, "avg/t_rel")
    assert d["n"] == 3 and d["mean"] == pytest.approx(-7.0 / 3)
    assert d["ci95"][1] < 0 and d["verdict"] == "activelo better"
    worse = paired_difference(runs, "random", "activelo", 9, 9, "avg/t_rel")
    assert worse["verdict"] == "random worse"
