"""What each arm trained on, against what its model reached: the composition of every run's
selected set at every evaluated budget (share of each scene type, mean snow rate and traffic of the
picks, from the pool's catalog) beside its test t_rel, overall and split into the test's open-scene
sequences and the rest; then the correlations over runs × budgets above the shared initial budget.

It answers "why does an arm beat another": e.g. whether ranking by error (SRL, the oracle) leans
toward scenes that are hard and stay hard. Correlation over a handful of runs is a pointer, not a
test: the composition variables are correlated with each other (read the matrix), and each run's
picks are not independent of its seed's model.

    python benchmarks/science/selection_composition.py --runs docs/results/runs \
        --tidy docs/results/tidy.csv --catalog POOL/catalog.parquet
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/
import harness  # noqa: E402

SCENES = ("open", "urban", "suburban")
COMPOSITION = (*SCENES, "snow_rate", "n_dynamic")


def run_states(runs: Path) -> dict[str, dict]:
    """Every ``<strategy>-s<seed>/state.json`` under ``runs`` (pieces nest), by run name."""
    out = {}
    for f in sorted(runs.rglob("state.json")):
        out[f.parent.name] = json.loads(f.read_text())
    return out


def composition_table(states: dict[str, dict], tidy: pd.DataFrame, catalog: pd.DataFrame) -> pd.DataFrame:
    """One row per (run, budget): the picks' composition up to that budget's round, and t_rel."""
    t = tidy[(tidy.metric == "t_rel") & tidy.sequence.notna()].copy()
    scene = catalog["scene"]
    t["open"] = t.sequence.map(scene) == "open"
    rows = []
    for name, st in states.items():
        mine = t[t.run == name]
        if mine.empty:
            continue
        for budget, r in mine.groupby("budget")["round"].first().items():
            sel = [s["sequence_id"] for s in st["selected"] if s["round"] <= r]
            missing = [s for s in sel if s not in catalog.index]
            if missing:
                raise SystemExit(f"{name}: selected sequences {missing[:3]} are not in the catalog given")
            q = catalog.loc[sel]
            ev = mine[mine.budget == budget]
            rows.append({
                "run": name, "strategy": st["strategy"], "seed": st["seed"], "budget": int(budget),
                "n_selected": len(sel),
                **{k: float((q.scene == k).mean()) for k in SCENES},
                "snow_rate": float(q.snow_rate.mean()), "n_dynamic": float(q.n_dynamic.mean()),
                "t_rel": float(ev.value.mean()),
                "t_rel_open": float(ev[ev.open].value.mean()),
                "t_rel_not_open": float(ev[~ev.open].value.mean()),
            })
    return pd.DataFrame(rows).sort_values(["budget", "strategy", "seed"]).reset_index(drop=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, required=True, help="Folder of run folders (pieces may nest).")
    ap.add_argument("--tidy", type=Path, required=True, help="compare's tidy.csv of those runs.")
    ap.add_argument("--catalog", type=Path, required=True, help="The pool's catalog.parquet (scene, snow_rate).")
    ap.add_argument("--out", type=Path, default=None, help="Write the per-run table here (csv).")
    a = ap.parse_args()
    import pyarrow.parquet as pq

    catalog = pq.read_table(a.catalog).to_pandas().set_index("sequence_id")
    tidy = pd.read_csv(a.tidy)
    d = composition_table(run_states(a.runs), tidy, catalog)
    if d.empty:
        raise SystemExit(f"no run of {a.runs} has rows in {a.tidy}")
    pool = catalog[catalog.split == "pool"]
    print("pool: " + ", ".join(f"{k} {float((pool.scene == k).mean()):.2f}" for k in SCENES)
          + f", snow rate {pool.snow_rate.mean():.2f} mm/h")
    with pd.option_context("display.width", 200):
        print(d.round(3).to_string(index=False))
        by = d.groupby(["budget", "strategy"])[["open", "snow_rate", "t_rel", "t_rel_open", "t_rel_not_open"]].mean()
        print("\nmean over seeds\n" + by.round(3).to_string())
    later = d[d.budget > d.budget.min()]
    cols = list(COMPOSITION) + ["t_rel", "t_rel_open", "t_rel_not_open"]
    corr = later[cols].corr()
    print(f"\ncorrelation over {len(later)} runs x budgets above {d.budget.min()} %\n" + corr.round(2).to_string())
    if a.out:
        d.to_csv(a.out, index=False)
    figures = {"n_run_budgets": int(len(later))}
    for k in COMPOSITION:
        figures[f"corr_{k}_t_rel"] = round(float(corr.loc[k, "t_rel"]), 3) if np.isfinite(corr.loc[k, "t_rel"]) else None
    for s, g in later.groupby("strategy"):
        figures[f"{s}_open_share"] = round(float(g.open.mean()), 3)
        figures[f"{s}_snow_rate_mm_h"] = round(float(g.snow_rate.mean()), 3)
    figures["pool_open_share"] = round(float((pool.scene == "open").mean()), 3)
    harness.report(figures)


if __name__ == "__main__":
    main()
