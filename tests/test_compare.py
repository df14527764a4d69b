"""`activelo compare` against a real MLflow SQLite store filled through the driver's Tracker (the
runs' mirror; tests/test_results.py has the run folders, the source)."""

import subprocess
import sys

import pytest

from activelo_dist.config import load_config
from activelo_dist.pipeline.compare import build_table, compare, load_runs
from activelo_dist.pipeline.state import RunState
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
    assert (m, n) == (7.0, 2) and sd == pytest.approx(2 ** 0.5)  # sample std of (6, 8), ddof 1
    assert t["table"][100]["full"]["avg/t_rel"][0] == pytest.approx(0.75)
    res = compare(store.mlflow_uri(), "cmp", tmp_path / "out")
    md = (tmp_path / "out" / "table.md").read_text()
    assert "| 9% | ActiveLO (n=1) | **4.00** |" in md
    assert "7.00 ± 1.41" in md
    # at 23 % random seed 1 has dynamic t_rel 2.0 but the mean 3.0 ties ActiveLO: both bold
    assert "| 23% | ActiveLO (n=1) | **3.00** |" in md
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


def test_mlflow_has_no_per_sequence_rows_so_the_analysis_says_no_data(store, tmp_path):
    md = compare(store.mlflow_uri(), "cmp", tmp_path / "out")["text"]
    assert "ActiveLO − Random @ 23/38/52 % | **primary** | 0 |" in md and "no data" in md
