"""Run folders → tidy table → Table I and the pre-stated analysis, without MLflow.

The run folders are written as the driver writes them (``RunState`` through ``save_state``, an
evaluation JSON per evaluated round in either layout); every expected number is computed by hand
in the comments."""

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from activelo_dist.config import CompareConfig, Comparison, load_config
from activelo_dist.errors import ActiveLOError
from activelo_dist.pipeline.protocol import round_eval_record, write_round_eval
from activelo_dist.pipeline.results import read_run_folder, read_run_folders, tidy_rows
from activelo_dist.pipeline.state import RunState, save_state
from activelo_dist.pipeline.stats import analyse, group_table
from activelo_dist.pipeline.strategies import get_strategy

SEQS = {"test_dyn0": "dynamic", "test_dyn1": "dynamic", "test_s1_0": "snowy_1", "test_s1_1": "snowy_1"}
BASE = {"test_dyn0": 4.0, "test_dyn1": 6.0, "test_s1_0": 1.5, "test_s1_1": 2.5}  # random's t_rel (%)
BUDGETS = {1: 23.2, 2: 37.7, 3: 52.2}  # round -> budget_pct (6 + 5 k of 69 sequences... rounded 23/38/52)
# activelo = random × exp(delta_s + c_b + e_q): the c_b and e_q average out, so d_s = delta_s
DELTA = [-0.3, -0.2, -0.1, -0.4, 0.1, -0.25]
C_B = {1: 0.05, 2: 0.0, 3: -0.05}
E_Q = {"test_dyn0": 0.02, "test_dyn1": -0.02, "test_s1_0": 0.01, "test_s1_1": -0.01}


def _eval(values: dict[str, float]) -> dict:
    """An evaluation JSON of pipeline/evaluate.py's shape (sequences dict, pooled groups, avg)."""
    groups = {}
    for g in sorted(set(SEQS.values())):
        v = [values[q] for q in SEQS if SEQS[q] == g]
        groups[g] = {"t_rel": float(np.mean(v)), "r_rel": float(np.mean(v)) / 2, "n_sequences": len(v)}
    avg = {"t_rel": float(np.mean([g["t_rel"] for g in groups.values()])),
           "r_rel": float(np.mean([g["r_rel"] for g in groups.values()]))}
    seqs = {q: {"sequence_id": q, "group": SEQS[q], "t_rel": v, "r_rel": v / 2, "n_segments": 30} for q, v in values.items()}
    return {"method": "x", "sequences": seqs, "groups": groups, "avg": avg}


def _flat(ev: dict) -> dict:
    out = {f"{g}/{k}": v[k] for g, v in ev["groups"].items() for k in ("t_rel", "r_rel")}
    out.update({f"avg/{k}": ev["avg"][k] for k in ("t_rel", "r_rel")})
    return out


def write_run(root, strategy, seed, per_round: dict[int, dict[str, float]], budgets: dict[int, float],
              keys: dict[int, str] | None = None, layout: str = "today", costs: dict | None = None):
    """A run folder: state.json with the round records, one evaluation file per evaluated round."""
    run_dir = root / f"{strategy}-s{seed}"
    st = RunState(strategy, seed, run_dir.name, finished=True)
    if costs:
        st.costs.update(costs)
    for r in sorted(per_round):
        ev = _eval(per_round[r])
        rec = st.round_record(r)
        rec.update(budget_pct=budgets[r], training_key=(keys or {}).get(r, f"{strategy}-{seed}-{r}"), metrics=_flat(ev))
        rec["wall_s"] = {"train": 10.0, "evaluate": 2.0}
        if layout == "today":
            (run_dir / f"eval_round{r:02d}").mkdir(parents=True, exist_ok=True)
            (run_dir / f"eval_round{r:02d}" / "evaluation.json").write_text(json.dumps(ev))
        else:  # the per-round file, as the driver writes it (budget, round, strategy, seed, rows)
            write_round_eval(run_dir, round_eval_record(ev, get_strategy(strategy), seed, r, budgets[r], 6))
    save_state(st, run_dir / "state.json")
    return run_dir


@pytest.fixture()
def runs(tmp_path):
    root = tmp_path / "runs"
    for s, delta in enumerate(DELTA):
        rnd = {r: {q: BASE[q] * (1 + 0.1 * s) for q in SEQS} for r in BUDGETS}
        act = {r: {q: rnd[r][q] * math.exp(delta + C_B[r] + E_Q[q]) for q in SEQS} for r in BUDGETS}
        # half the seeds in today's layout, half in the per-round layout: one reader for both
        layout = "today" if s % 2 == 0 else "per-round"
        write_run(root, "random", s, rnd, BUDGETS, layout=layout, costs={"sequence_epochs": 100})
        write_run(root, "activelo", s, act, BUDGETS, layout=layout, costs={"sequence_epochs": 100})
    return root


def test_primary_endpoint_equals_the_hand_computed_value(runs):
    rows = tidy_rows(read_run_folders(runs))
    res = analyse(rows, "activelo", "random", [23, 38, 52])
    assert res["seeds"] == [0, 1, 2, 3, 4, 5] and res["d"] == pytest.approx(DELTA, abs=1e-12)
    # mean = -1.15 / 6; sample sd of DELTA = sqrt(0.1520833 / 5) = 0.174404; t(0.975, 5) = 2.570582
    assert res["mean"] == pytest.approx(-1.15 / 6)
    half = 2.5705818366 * math.sqrt(0.15208333333 / 5) / math.sqrt(6)
    assert res["ci95"] == pytest.approx([-1.15 / 6 - half, -1.15 / 6 + half], abs=1e-8)
    # sign flip: |sum| >= 1.15 for the subsets S of flipped seeds with sum_S(delta) >= 0 ({}, {+0.1},
    # {+0.1, -0.1}) and their complements: 6 of 64 patterns
    assert res["p"] == pytest.approx(6 / 64)
    assert res["status"] == "ok" and not res["decided"]  # the t interval excludes 0, the exact test does not decide
    assert res["ratio"] == pytest.approx(math.exp(-1.15 / 6))


def test_fewer_than_six_seeds_are_not_decidable(runs):
    for s in (4, 5):
        shutil.rmtree(runs / f"activelo-s{s}")
    res = analyse(tidy_rows(read_run_folders(runs)), "activelo", "random", [23, 38, 52])
    assert res["n"] == 4 and res["status"] == "n < 6" and res["p_min"] == pytest.approx(2 / 16)
    assert res["p"] == pytest.approx(2 / 16) and not res["decided"]  # all four negative: the smallest p there is


def test_table_one_std_is_the_sample_std(runs):
    t = group_table(tidy_rows(read_run_folders(runs)))
    # random's dynamic t_rel per seed: mean(4, 6) × (1 + 0.1 s) = 5 × (1.0 … 1.5)
    vals = [5.0 * (1 + 0.1 * s) for s in range(6)]
    m, sd, n = t["table"][23]["random"]["dynamic/t_rel"]
    assert n == 6 and m == pytest.approx(np.mean(vals)) and sd == pytest.approx(np.std(vals, ddof=1))
    assert sd != pytest.approx(np.std(vals))


def test_compare_from_run_folders_without_mlflow(runs, tmp_path):
    code = ("import sys; from activelo_dist.pipeline.compare import compare_runs;"
            f"r = compare_runs({str(runs)!r}, {str(tmp_path / 'out')!r});"
            "print('mlflow' in sys.modules, r['n_runs'])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "12"]
    md = (tmp_path / "out" / "table.md").read_text()
    assert "sample standard deviation (ddof 1)" in md and "| 23% | Random (n=6) |" in md
    assert "ActiveLO − Random @ 23/38/52 % | **primary** | 6 |" in md
    assert "test_s1_1" in md  # per-sequence tables
    tidy = (tmp_path / "out" / "tidy.csv").read_text().splitlines()
    assert tidy[0] == "run,strategy,seed,round,budget,model,group,sequence,metric,value"
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "out" / "tidy.parquet").num_rows == len(tidy) - 1
    # the CLI, with a tracking URI that could not be reached: the run folders need none
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "compare", "--runs", str(runs), "--out",
                        str(tmp_path / "cli"), "--set", "storage.mlflow_uri=http://127.0.0.1:9/"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "ActiveLO − Random @ 23/38/52 %" in r.stdout


def test_a_run_copied_twice_is_counted_once_and_two_results_are_refused(runs, tmp_path):
    shutil.copytree(runs / "random-s0", runs / "old" / "random-s0")  # e.g. committed twice
    recs = read_run_folders(runs)
    assert sum(1 for r in recs if r.key() == ("random", 0)) == 1
    t = group_table(tidy_rows(recs))
    assert t["table"][23]["random"]["dynamic/t_rel"][2] == 6
    from activelo_dist.pipeline.compare import compare_runs

    md = compare_runs(runs, tmp_path / "out")["text"]
    assert md.count("| random-s0 |") == 1  # the cost table
    st = json.loads((runs / "old" / "random-s0" / "state.json").read_text())
    st["rounds"][1]["metrics"]["dynamic/t_rel"] += 1.0
    (runs / "old" / "random-s0" / "state.json").write_text(json.dumps(st))
    shutil.rmtree(runs / "old" / "random-s0" / "eval_round01")
    with pytest.raises(ActiveLOError, match="two different results for random seed 0"):
        read_run_folders(runs)


def test_arms_sharing_their_model_are_not_compared(tmp_path):
    root = tmp_path / "runs"
    vals = {0: {q: BASE[q] for q in SEQS}}
    for s in range(6):
        write_run(root, "activelo", s, vals, {0: 8.7}, keys={0: f"itss-{s}"})
        write_run(root, "srl", s, vals, {0: 8.7}, keys={0: f"itss-{s}"})
    rows = tidy_rows(read_run_folders(root))
    assert analyse(rows, "activelo", "srl", [9])["status"] == "shared model"
    cc = CompareConfig(secondary=[Comparison(a="activelo", b="srl", budgets=[9])])
    from activelo_dist.pipeline.stats import analysis

    an = analysis(rows, cc)
    assert an["secondary"][0]["p_holm"] == 1.0 and not an["secondary"][0]["decided"]
    assert an["primary"]["status"] == "no data"


def test_state_only_rounds_give_group_rows(tmp_path):
    """A run folder whose evaluation folder is gone still gives its pooled values (no sequences)."""
    d = write_run(tmp_path, "random", 0, {0: {q: BASE[q] for q in SEQS}}, {0: 8.7})
    shutil.rmtree(d / "eval_round00")
    rec = read_run_folder(d)
    assert {r["sequence"] for r in rec.rows} == {""}
    assert {(r["group"], r["metric"]) for r in rec.rows} >= {("dynamic", "t_rel"), ("avg", "t_rel")}


def test_mlflow_duplicates_count_once(tmp_path):
    from activelo_dist.pipeline.compare import compare
    from activelo_dist.pipeline.tracking import Tracker

    cfg = load_config(None, [f"storage.root={tmp_path}", "tracking.experiment=dup"])
    for _ in range(2):  # two processes on one storage root: two MLflow runs random-s0
        st = RunState("random", 0, "random-s0")
        tr = Tracker(cfg, st, lambda: None)
        tr.start("random", 0)
        tr.log_round(0, {"budget_pct": 8.7, "dynamic/t_rel": 5.0, "avg/t_rel": 5.0, "cost_sequence_epochs": 60})
    md = compare(cfg.mlflow_uri(), "dup", tmp_path / "out")["text"]
    assert "| 9% | Random (n=1) |" in md
    assert md.count("| random-s0 |") == 1


def test_only_run_folders_are_read_and_a_bad_state_names_its_file(runs):
    (runs / "ray_results" / "train-x").mkdir(parents=True)
    (runs / "ray_results" / "train-x" / "state.json").write_text("{}")  # another tool's state.json
    assert len(read_run_folders(runs)) == 12
    (runs / "random-s0" / "state.json").write_text("{\"seed\": 0}")
    from activelo_dist.errors import DataError

    with pytest.raises(DataError, match=r"random-s0/state.json: not a run state"):
        read_run_folders(runs)


def test_table_json_is_strict_json(runs, tmp_path):
    from activelo_dist.pipeline.compare import compare_runs

    compare_runs(runs, tmp_path / "out")  # the srl/oracle/full comparisons have no data: NaN means
    out = json.loads((tmp_path / "out" / "table.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert out["analysis"]["primary"]["p"] == pytest.approx(6 / 64)
    assert out["analysis"]["secondary"][3]["status"] == "no data" and out["analysis"]["secondary"][3]["mean"] is None


def test_paper_costs_from_the_run_folder_match_the_old_benchmark(tmp_path):
    """6 ITSS sequences of 69, +10 per round for 3 rounds, 10 / 5 epochs, full 15: the paper's
    formulas give L_train 450 (60 + (16 + 26 + 36) × 5), L_remain 159 (63 + 53 + 43), L_full 1035."""
    from activelo_dist.config import write_config
    from activelo_dist.pipeline.state import SelectionEntry

    cfg = load_config(None, ["ais.h=10", "strategy.epochs_init=10", "strategy.epochs_round=5",
                             "strategy.epochs_full=15", "strategy.rounds=3"])
    d = write_run(tmp_path, "activelo", 0, {3: {q: BASE[q] for q in SEQS}}, {3: 100 * 36 / 69})
    st = json.loads((d / "state.json").read_text())
    st["selected"] = [SelectionEntry(f"s{i}", 0 if i < 6 else 1 + (i - 6) // 10, "x").to_json() for i in range(36)]
    st["rounds"][3]["n_selected"] = 36
    (d / "state.json").write_text(json.dumps(st))
    write_config(cfg, d / "config.yaml")
    c = read_run_folder(d).costs
    assert (c["paper_L_train"], c["paper_L_remain"], c["paper_L_full"]) == (450, 159, 1035)
