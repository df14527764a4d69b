"""How much of a benchmark arm's result is its selection, and how much its seed: per evaluated
budget, each arm's per-seed endpoint (the mean log t_rel over the test sequences, the primary
endpoint's per-sequence measure) and its spread over seeds, beside the spread of the paired
difference of two arms that share each seed's training order and start but select differently.

Where the seed's share is large and the paired spread small, what an arm selects moves its
result far less than which seed it trains with: a selection effect can be measured precisely (the
paired design removes the seed) and still be too small to matter. The correlation of one arm's
per-seed endpoint between its first and later budgets says how much a seed's first model (the
same ITSS set in every arm) decides what the later ones reach.

    python benchmarks/science/seed_vs_selection.py --tidy docs/results/no-open/tidy.csv --a oracle --b random
    python benchmarks/science/seed_vs_selection.py --tidy docs/results/no-open/tidy.csv --a oracle --b random \\
        --exclude test_dyn1 test_dyn4 test_s2_3 test_s2_4      # without the open test sequences
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from activelo_dist.core.stats import seed_components

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/
import harness  # noqa: E402


def per_seed_endpoint(tidy: pd.DataFrame, metric: str, arms: tuple[str, str], exclude: set[str]) -> pd.DataFrame:
    """Rows (strategy, budget, seed) -> the mean log ``metric`` over the test sequences both ``arms``
    have at that seed and budget (as compare's log ratio pairs them, so ``a - b`` is its per-budget d)."""
    t = tidy[(tidy.metric == metric) & tidy.sequence.notna() & ~tidy.sequence.isin(exclude) & tidy.strategy.isin(arms)]
    for arm in arms:
        if arm not in set(t.strategy):
            raise SystemExit(f"no per-sequence {metric} rows of arm {arm!r}; the table has {sorted(set(tidy.strategy))}")
    if (t.value <= 0).any():
        raise SystemExit(f"per-sequence {metric} must be > 0 for a log ratio; found {t.value.min()}")
    both = t.groupby(["budget", "seed", "sequence"]).strategy.transform("nunique") == len(set(arms))
    t = t[both]
    if t.empty:
        raise SystemExit(f"no test sequence has {metric} of both {arms} at one seed and budget")
    return t.assign(l=np.log(t.value)).groupby(["strategy", "budget", "seed"]).agg(
        endpoint=("l", "mean"), n_sequences=("sequence", "nunique")).reset_index()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tidy", type=Path, required=True, help="compare's tidy.csv (or .parquet).")
    ap.add_argument("--a", required=True, help="First arm (strategy name).")
    ap.add_argument("--b", required=True, help="Second arm, paired by seed.")
    ap.add_argument("--metric", default="t_rel")
    ap.add_argument("--exclude", nargs="*", default=[], help="Test sequences to leave out.")
    a = ap.parse_args()
    tidy = pd.read_parquet(a.tidy) if a.tidy.suffix == ".parquet" else pd.read_csv(a.tidy)
    e = per_seed_endpoint(tidy, a.metric, (a.a, a.b), set(a.exclude))
    wide = e.pivot_table(index=["budget", "seed"], columns="strategy", values="endpoint")
    figures: dict = {"n_sequences_max": int(e.n_sequences.max()), "n_sequences_min": int(e.n_sequences.min())}
    print(f"per-seed mean log {a.metric} over the test sequences; d = {a.a} - {a.b}")
    print(f"{'budget':>6} {'n':>3} {'sd ' + a.a:>12} {'sd ' + a.b:>12} {'sd d':>8} {'r':>6} {'seed share':>10}")
    for budget, g in wide.groupby(level="budget"):
        g = g[[a.a, a.b]].dropna()
        c = seed_components(g[a.a].to_numpy(), g[a.b].to_numpy())
        print(f"{budget:>6} {c['n']:>3} {c['sd_a']:>12.4f} {c['sd_b']:>12.4f} {c['sd_d']:>8.4f} {c['r']:>6.2f} {c['shared']:>10.2f}")
        figures[f"b{budget}_sd_{a.b}_log"] = round(c["sd_b"], 4)
        figures[f"b{budget}_sd_d_log"] = round(c["sd_d"], 4)
        figures[f"b{budget}_seed_share"] = None if np.isnan(c["shared"]) else round(c["shared"], 3)
    arm_b = wide[a.b].unstack("budget").dropna()
    first = min(arm_b.columns)
    print(f"\n{a.b}: per-seed endpoint by budget (rows: seeds), and its correlation with the {first} % model's")
    print(arm_b.round(3).to_string())
    for budget in arm_b.columns:
        if budget != first and len(arm_b) > 2:
            r = float(np.corrcoef(arm_b[first], arm_b[budget])[0, 1])
            print(f"  r({first} %, {budget} %) = {r:+.2f}")
            figures[f"r_{a.b}_b{first}_b{budget}"] = round(r, 3)
    figures["n_seeds"] = int(len(arm_b))
    harness.report(figures)


if __name__ == "__main__":
    main()
