"""The paper's protocol through `activelo run`: ITSS set shared by random, random_init, budgets,
the lr drop of the full run, the per-round evaluation files, the AIS-term diagnostics, the oracle.

Real parts: local Ray started by the CLI, Ray Train, Ray Data scoring, cvxpy ITSS, MLflow in
SQLite. The pool is the synthetic `tiny` preset (2 general + 3 snowy pool sequences).
"""

import json

import pytest

from tests.helpers import run_tiny_loop

pytestmark = [pytest.mark.slow, pytest.mark.ray]

NAMES = ["activelo", "random", "random_init", "full", "oracle"]


@pytest.fixture(scope="module")
def protocol_run(tiny_pool, tmp_path_factory):
    # u = 2 of 5 (40 %), +1 per round for 2 rounds (60, 80 %); evaluate at 40 and 80 % only
    def edit(text):
        text = text.replace("  names: [activelo]\n", f"  names: [{', '.join(NAMES)}]\n")
        return text.replace("  rounds: 1\n", "  rounds: 2\n  epochs_full: 2\n  eval_budgets_pct: [40, 80]\n")

    root, _, _ = run_tiny_loop(tmp_path_factory.mktemp("protocol"), "protocol", tiny_pool, edit, timeout=1200)
    return root


def _state(root, name):
    return json.loads((root / "runs" / "protocol" / f"{name}-s0" / "state.json").read_text())


def _domain(tiny_pool):
    from activelo_dist.data.catalog import read_catalog

    t = read_catalog(tiny_pool)
    return dict(zip(t.column("sequence_id").to_pylist(), t.column("domain").to_pylist(), strict=True))


def test_random_builds_on_the_itss_set_and_random_init_draws_from_the_domain(protocol_run, tiny_pool):
    dom = _domain(tiny_pool)
    act, rnd, ri = (_state(protocol_run, n) for n in ("activelo", "random", "random_init"))
    itss = {s["sequence_id"] for s in act["selected"] if s["round"] == 0}
    r0 = {s["sequence_id"] for s in rnd["selected"] if s["round"] == 0}
    assert r0 == itss and {dom[s] for s in r0} == {"general"}
    assert {s["reason"] for s in rnd["selected"] if s["round"] == 0} == {"itss"}
    # every later set of the random arm contains the ITSS set; the additions are random picks
    for k in (1, 2):
        assert itss <= {s["sequence_id"] for s in rnd["selected"] if s["round"] <= k}
    assert [s["round"] for s in rnd["selected"]] == [0, 0, 1, 2]
    # random_init: the ITSS ablation, its initial set from itss.domain, no rounds
    assert {dom[s["sequence_id"]] for s in ri["selected"]} == {"general"}
    assert {s["reason"] for s in ri["selected"]} == {"random init (general)"}
    assert ri["finished"] and ri["steps_done"] == ["init", "train:0", "eval:0"]


def test_every_configured_budget_is_evaluated_and_written_to_the_run_folder(protocol_run):
    run = protocol_run / "runs" / "protocol" / "activelo-s0"
    st = _state(protocol_run, "activelo")
    evals = [s for s in st["steps_done"] if s.startswith("eval:")]
    assert evals == ["eval:0", "eval:2"]  # 40 % and 80 %; 60 % is not a configured budget
    assert sorted(p.name for p in run.glob("eval_r*.json")) == ["eval_r0.json", "eval_r2.json"]
    rec = json.loads((run / "eval_r2.json").read_text())
    assert (rec["strategy"], rec["seed"], rec["round"], rec["budget_pct"]) == ("activelo", 0, 2, 80.0)
    assert rec["rows"] and {"sequence_id", "group", "t_rel", "r_rel", "rpe_t", "rpe_r", "n_segments"} <= set(rec["rows"][0])
    assert rec["avg"]["rpe_t"] == pytest.approx(st["rounds"][2]["metrics"]["avg/rpe_t"])
    full = json.loads((protocol_run / "runs/protocol/full-s0/eval_r0.json").read_text())
    assert full["budget_pct"] == 100.0 and not full["diagnostic"]
    oracle = json.loads((protocol_run / "runs/protocol/oracle-s0/eval_r2.json").read_text())
    assert oracle["diagnostic"]


def test_the_full_run_reaches_the_lr_drop(protocol_run):
    full = _state(protocol_run, "full")
    assert full["rounds"][0]["lr"] == [1e-3, 1e-4]  # epochs_full 2, drop after epochs_init 1
    act = _state(protocol_run, "activelo")
    assert [rec["lr"] for rec in act["rounds"]] == [[1e-3], [1e-4], [1e-4]]


def test_ais_term_diagnostics_per_round_in_state_and_mlflow(protocol_run):
    st = _state(protocol_run, "activelo")
    for r in (0, 1):
        d = st["rounds"][r]["ais_terms"]
        assert set(d) == {"ais_top_h_not_in_srl", "ais_top_h_not_in_pil", "ais_kendall_tau_srl_pil", "ais_pil_below_floor"}
        assert 0 <= d["ais_top_h_not_in_srl"] <= 1 and 0 <= d["ais_top_h_not_in_pil"] <= 1
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{protocol_run}/mlflow.db")
    hist = client.get_metric_history(st["mlflow_run_id"], "ais_top_h_not_in_srl")
    assert sorted(m.step for m in hist) == [0, 1]


def test_the_oracle_ranks_by_true_error(protocol_run):
    import pyarrow.parquet as pq

    st = _state(protocol_run, "oracle")
    t = pq.read_table(protocol_run / "runs/protocol/oracle-s0/scores_round00.parquet")
    assert "oracle_error" in t.column_names and "srl" not in t.column_names
    err = dict(zip(t.column("sequence_id").to_pylist(), t.column("oracle_error").to_pylist(), strict=True))
    pick = [s["sequence_id"] for s in st["selected"] if s["round"] == 1]
    assert pick == [max(sorted(err), key=err.get)]  # the largest true error (ties: first id)
    assert all(v > 0 for v in err.values())
