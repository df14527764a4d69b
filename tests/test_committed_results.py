"""The benchmark's committed run folders (docs/results/runs/) stay readable, and the analysis they
give is the one docs/results/table.json (and so docs/results.md) reports."""

import json
import math
from pathlib import Path

from activelo_dist.config import load_config
from activelo_dist.pipeline.results import read_run_folders, tidy_rows
from activelo_dist.pipeline.stats import analysis

REPO = Path(__file__).resolve().parents[1]
RUNS = REPO / "docs" / "results" / "runs"


def test_committed_runs_are_read_and_give_the_committed_primary_endpoint():
    recs = read_run_folders(RUNS)
    keys = {r.key() for r in recs}
    assert {("activelo", 0), ("random", 0), ("oracle", 0), ("activelo", 1), ("random", 1), ("oracle", 1)} <= keys
    for r in recs:  # every loop run of the protocol is evaluated at the configured budgets
        if r.strategy in ("activelo", "random", "oracle"):
            assert {row["budget"] for row in r.rows} == {9, 23, 38, 52}, r.run
            assert {row["sequence"] for row in r.rows if row["sequence"]} and \
                len({row["sequence"] for row in r.rows if row["sequence"]}) == 18, r.run
    cfg = load_config(REPO / "configs" / "benchmark.yaml")
    an = analysis(tidy_rows(recs), cfg.compare)
    committed = json.loads((REPO / "docs" / "results" / "table.json").read_text())["analysis"]
    assert an["primary"]["seeds"] == committed["primary"]["seeds"]
    assert all(math.isclose(x, y, rel_tol=1e-12) for x, y in zip(an["primary"]["d"], committed["primary"]["d"], strict=True))
    assert an["primary"]["decided"] is False  # n < 6: the plan cannot decide, and says so
