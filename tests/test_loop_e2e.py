"""The whole active loop as a user runs it (`activelo run`), and a run killed mid-way and resumed.

Real parts: a local Ray cluster started by the CLI, Ray Train, Ray Data scoring, cvxpy ITSS,
MLflow in SQLite, files on disk. The pool is the synthetic `tiny` preset (no KITTI needed).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import TINY_LOOP_CONFIG

pytestmark = [pytest.mark.slow, pytest.mark.ray]

TINY = TINY_LOOP_CONFIG.replace("{experiment}", "e2e")


def _write_cfg(tmp: Path, catalog: Path) -> Path:
    p = tmp / "cfg.yaml"
    p.write_text(TINY.format(root=tmp / "root", catalog=catalog))
    return p


def _env() -> dict:
    """This environment without MLflow URIs an earlier test may have exported (mlflow does)."""
    return {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "ACTIVELO_MLFLOW_URI")}


def _run(cfg: Path, timeout=600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "activelo_dist", "run", "--config", str(cfg)],
                          capture_output=True, text=True, timeout=timeout, env=_env())


def _state(root: Path) -> dict:
    return json.loads((root / "runs" / "e2e" / "activelo-s0" / "state.json").read_text())


@pytest.fixture(scope="module")
def uninterrupted(tiny_pool, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("full_run")
    cfg = _write_cfg(tmp, tiny_pool)
    t0 = time.perf_counter()
    r = _run(cfg)
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp / "root", r, time.perf_counter() - t0


def test_run_completes_and_logs_everything(uninterrupted):
    root, r, wall = uninterrupted
    assert "activelo-s0: 3 sequences" in r.stdout
    st = _state(root)
    assert st["finished"]
    assert st["steps_done"] == ["init", "train:0", "eval:0", "score:0", "select:0", "train:1", "eval:1"]
    sel = st["selected"]
    assert [s["round"] for s in sel] == [0, 0, 1]
    assert {s["reason"] for s in sel[:2]} == {"itss"}
    assert st["costs"]["sequence_epochs"] == 2 * 1 + 3 * 1
    assert st["costs"]["sequence_passes_scored"] == 3  # 5 pool sequences - 2 selected
    # the round-0 scores cover exactly the remaining pool
    import pyarrow.parquet as pq

    scores = pq.read_table(root / "runs/e2e/activelo-s0/scores_round00.parquet")
    chosen0 = {s["sequence_id"] for s in sel[:2]}
    assert set(scores.column("sequence_id").to_pylist()) == {"clear000", "clear001", "snow000", "snow001", "snow002"} - chosen0
    assert sel[2]["sequence_id"] in scores.column("sequence_id").to_pylist()
    # MLflow: the run, its per-round metrics and artifacts
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{root}/mlflow.db")
    exp = client.get_experiment_by_name("e2e")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`activelo.kind` = 'loop'")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    itss = client.search_runs([exp.experiment_id], filter_string="tags.`mlflow.runName` = 'itss'")
    assert len(itss) == 1  # ITSS logged its selection in the same experiment
    run = runs[0]
    hist = client.get_metric_history(run.info.run_id, "budget_pct")
    assert sorted({m.step for m in hist}) == [0, 1]
    assert "avg/rpe_t" in run.data.metrics and "cost_sequence_epochs" in run.data.metrics
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"round00", "round01", "final", "config.yaml"} <= arts
    final = {a.path for a in client.list_artifacts(run.info.run_id, "final")}
    assert "final/model" in final and "final/selected_final.json" in final
    assert (root / "runs/e2e/activelo-s0/eval_round01/evaluation.json").is_file()
    # the run's Table I is built from its run folders (tidy table beside it), not read back from MLflow
    assert (root / "runs/e2e/compare/tidy.csv").is_file() and "| ActiveLO (n=1) |" in r.stdout


def test_compare_reads_the_run_back(uninterrupted, tmp_path):
    root, _, _ = uninterrupted
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "compare", "--experiment", "e2e", "--out", str(tmp_path),
                        "--set", f"storage.root={root}"], capture_output=True, text=True, timeout=120, env=_env())
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "table.md").read_text()
    assert "ActiveLO" in md and "avg rpe_t" in md
    # the run folders give the same Table I (and per-sequence rows MLflow does not hold)
    r = subprocess.run([sys.executable, "-m", "activelo_dist", "compare", "--runs", str(root / "runs" / "e2e"),
                        "--out", str(tmp_path / "folders")], capture_output=True, text=True, timeout=120, env=_env())
    assert r.returncode == 0, r.stderr
    table = md[:md.index("## Analysis")]
    assert (tmp_path / "folders" / "table.md").read_text().startswith(table)
    tidy = (tmp_path / "folders" / "tidy.csv").read_text()
    assert ",test_" in tidy  # per-sequence rows


def test_killed_run_resumes_to_the_same_selection(uninterrupted, tiny_pool, tmp_path):
    """Kill the job (SIGKILL to its process group) after a completed step, start it again."""
    root_ref, _, _ = uninterrupted
    cfg = _write_cfg(tmp_path, tiny_pool)
    root = tmp_path / "root"
    state_file = root / "runs" / "e2e" / "activelo-s0" / "state.json"
    proc = subprocess.Popen([sys.executable, "-m", "activelo_dist", "run", "--config", str(cfg)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=_env())
    killed_after = None
    deadline = time.time() + 500
    try:
        while time.time() < deadline and proc.poll() is None:
            if state_file.is_file():
                steps = json.loads(state_file.read_text())["steps_done"]
                if "eval:0" in steps:  # mid-round: scoring and selection of round 0 still to come
                    killed_after = list(steps)
                    os.killpg(proc.pid, signal.SIGKILL)
                    break
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert killed_after is not None, "the run finished or stalled before it could be killed"
    assert "select:0" not in killed_after
    time.sleep(2)
    r = _run(cfg)
    assert r.returncode == 0, r.stderr[-3000:]
    st, ref = _state(root), _state(root_ref)
    assert st["finished"]
    # nothing repeated: each step once; nothing lost: the same selection as the uninterrupted run
    assert st["steps_done"] == ref["steps_done"]
    assert [s["sequence_id"] for s in st["selected"]] == [s["sequence_id"] for s in ref["selected"]]
    assert st["costs"] == ref["costs"]
