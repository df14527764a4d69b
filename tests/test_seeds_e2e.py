"""Every strategy over seeds in one `activelo run`, reuse of identical work, classical rows.

Real parts: local Ray started by the CLI, Ray Train, Ray Data scoring, cvxpy ITSS, MLflow in
SQLite. The pool is the synthetic `tiny` preset (no KITTI needed).
"""

import json
import subprocess
import sys

import pytest

from tests.helpers import run_tiny_loop

pytestmark = [pytest.mark.slow, pytest.mark.ray]


@pytest.fixture(scope="module")
def seeded_run(tiny_pool, tmp_path_factory):
    def edit(text):
        text = text.replace("  names: [activelo]\n", "  names: [activelo, srl, random]\n  seeds: [0, 1]\n")
        return text + "baselines:\n  methods: [kiss-icp]\n"

    return run_tiny_loop(tmp_path_factory.mktemp("seeds"), "seeds", tiny_pool, edit)


def _state(root, name):
    return json.loads((root / "runs" / "seeds" / name / "state.json").read_text())


def test_every_strategy_runs_every_seed_and_shares_identical_work(seeded_run):
    root, _, _ = seeded_run
    runs = {f"{s}-s{k}": _state(root, f"{s}-s{k}") for s in ("activelo", "srl", "random") for k in (0, 1)}
    assert all(st["finished"] for st in runs.values())
    key = {n: [rec["training_key"] for rec in st["rounds"]] for n, st in runs.items()}
    # same ITSS set and seed: activelo and srl share their round-0 model; another seed trains anew
    assert key["activelo-s0"][0] == key["srl-s0"][0]
    assert key["activelo-s1"][0] == key["srl-s1"][0]
    assert key["activelo-s0"][0] != key["activelo-s1"][0]
    assert runs["srl-s0"]["rounds"][0]["training_reused"] and not runs["activelo-s0"]["rounds"][0]["training_reused"]
    # the shared round-0 model was scored once per seed: srl-s0 got activelo-s0's very scores
    import pyarrow.parquet as pq

    a = pq.read_table(root / "runs/seeds/activelo-s0/scores_round00.parquet")
    b = pq.read_table(root / "runs/seeds/srl-s0/scores_round00.parquet")
    assert a.equals(b)
    c = pq.read_table(root / "runs/seeds/activelo-s1/scores_round00.parquet")
    assert c.column("pil").to_pylist() != a.column("pil").to_pylist()  # other seed, other augmentations
    # the same round-0 evaluation for activelo-s0 and srl-s0
    assert runs["activelo-s0"]["rounds"][0]["metrics"] == runs["srl-s0"]["rounds"][0]["metrics"]
    # random adds to the same ITSS initial set (the paper's protocol), so it shares that round-0 model too
    for k in (0, 1):
        rnd, act = runs[f"random-s{k}"], runs[f"activelo-s{k}"]
        assert {s["reason"] for s in rnd["selected"] if s["round"] == 0} == {"itss"}
        assert [s["sequence_id"] for s in rnd["selected"] if s["round"] == 0] == \
            [s["sequence_id"] for s in act["selected"] if s["round"] == 0]
        assert key[f"random-s{k}"][0] == key[f"activelo-s{k}"][0]


def test_compare_reads_the_run_folders_with_seeds_shared_models_and_classical_rows(seeded_run, tmp_path):
    root, _, env = seeded_run
    runs = root / "runs" / "seeds"
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "compare", "--runs", str(runs), "--baselines",
                        str(root / "baselines"), "--out", str(tmp_path)], capture_output=True, text=True, timeout=120,
                       env=env)
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "table.md").read_text()
    assert "ActiveLO (n=2)" in md and "Random (n=2)" in md and "SRL (n=2)" in md
    assert "kiss-icp (classical)" in md
    out = json.loads((tmp_path / "table.json").read_text())
    assert [b["method"] for b in out["baselines"]] == ["kiss-icp"]
    assert any(k.startswith("avg/") for k in out["baselines"][0]["metrics"])
    assert sorted((x["strategy"], x["seed"]) for x in out["runs"]) == sorted(
        (s, k) for s in ("activelo", "srl", "random") for k in (0, 1))
    # srl-s0 reused activelo-s0's round-0 evaluation (kept under shared_training): its per-sequence rows
    # are read from there, and the two arms are not compared at that budget (one model by construction)
    from activelo_dist.pipeline.results import read_run_folders, tidy_rows
    from activelo_dist.pipeline.stats import analyse

    rows = tidy_rows(read_run_folders(runs))
    b0 = round(_state(root, "activelo-s0")["rounds"][0]["budget_pct"])
    srl0 = {(r["sequence"], r["metric"]): r["value"] for r in rows
            if r["strategy"] == "srl" and r["seed"] == 0 and r["round"] == 0 and r["sequence"]}
    act0 = {(r["sequence"], r["metric"]): r["value"] for r in rows
            if r["strategy"] == "activelo" and r["seed"] == 0 and r["round"] == 0 and r["sequence"]}
    assert srl0 and srl0 == act0
    assert analyse(rows, "activelo", "srl", [b0], metric="rpe_t")["status"] == "shared model"
    assert analyse(rows, "activelo", "random", [b0], metric="rpe_t")["n"] == 2  # random trains its own


def test_a_second_run_reuses_the_baselines(seeded_run):
    root, _, _ = seeded_run
    files = sorted((root / "baselines").glob("kiss-icp-*.json"))
    assert len(files) == 1
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{root}/mlflow.db")
    exp = client.get_experiment_by_name("seeds")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`activelo.kind` = 'baseline'")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
