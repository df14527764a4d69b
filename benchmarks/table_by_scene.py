"""Side-by-side table of evaluation results (``activelo evaluate`` / ``activelo baseline`` JSONs).

Rows per method: t_rel / r_rel per test group and Avg (as the JSON has them), then the same split
by scene type (urban / suburban / open, from the catalog's ``scene`` column; segment-weighted means
of the sequences), and per sequence the best method, with the share of sequences whose best
t_rel is above 10 % (overall and per group).

    python benchmarks/table_by_scene.py --catalog POOL/catalog.parquet RES1.json RES2.json ...

Prints markdown; the last line is one JSON object {method: {group or scene: t_rel}}.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def weighted(seqs: list[dict], key: str) -> float:
    w = np.array([max(1, s.get("n_segments", 0)) for s in seqs], float)
    v = np.array([s[key] for s in seqs], float)
    ok = np.isfinite(v)
    return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--catalog", required=True)
    ap.add_argument("results", nargs="+")
    args = ap.parse_args()
    import pyarrow.parquet as pq

    cat = pq.read_table(args.catalog, columns=["sequence_id", "scene", "snow_rate"]).to_pylist()
    scene = {r["sequence_id"]: r["scene"] for r in cat}
    rate = {r["sequence_id"]: r["snow_rate"] or 0.0 for r in cat}
    res = [json.loads(Path(p).read_text()) for p in args.results]
    groups = list(res[0]["groups"])
    cells: dict = {}
    print("| method | " + " | ".join(groups) + " | Avg |")
    print("|---|" + "---|" * (len(groups) + 1))
    for r in res:
        m = r["method"]
        cells[m] = {g: r["groups"][g]["t_rel"] for g in groups} | {"Avg": r["avg"]["t_rel"]}
        print(f"| {m} | " + " | ".join(f"{r['groups'][g]['t_rel']:.2f} / {r['groups'][g]['r_rel']:.2f}" for g in groups)
              + f" | {r['avg']['t_rel']:.2f} / {r['avg']['r_rel']:.2f} |")
    print()
    kinds = [("urban+suburban, clear", lambda s: s["weather"] == "clear" and scene[s["sequence_id"]] != "open"),
             ("urban+suburban, snow", lambda s: s["weather"] != "clear" and scene[s["sequence_id"]] != "open"),
             ("open, snow", lambda s: s["weather"] != "clear" and scene[s["sequence_id"]] == "open")]
    print("| method | " + " | ".join(k for k, _ in kinds) + " |")
    print("|---|" + "---|" * len(kinds))
    for r in res:
        seqs = [s for s in r["sequences"].values() if s.get("error") is None]
        vals = []
        for name, f in kinds:
            sel = [s for s in seqs if f(s)]
            t, rr = weighted(sel, "t_rel"), weighted(sel, "r_rel")
            cells[r["method"]][name] = t
            vals.append(f"{t:.2f} / {rr:.2f} ({len(sel)})")
        print(f"| {r['method']} | " + " | ".join(vals) + " |")
    print()
    ids = list(res[0]["sequences"])
    print("| sequence | group | scene | snow (mm/h) | " + " | ".join(r["method"] for r in res) + " |")
    print("|---|---|---|---|" + "---|" * len(res))
    best_by_group: dict[str, list[float]] = {}
    for sid in ids:
        s0 = res[0]["sequences"][sid]
        vals = [r["sequences"].get(sid, {}).get("t_rel", float("nan")) for r in res]
        vals = [float("nan") if v is None else v for v in vals]
        best = int(np.nanargmin(vals))
        best_by_group.setdefault(s0["group"], []).append(vals[best])
        print(f"| {sid} | {s0['group']} | {scene[sid]} | {rate[sid]:.2f} | " + " | ".join(
            (f"**{v:.2f}**" if i == best else f"{v:.2f}") for i, v in enumerate(vals)) + " |")
    everything = [v for vs in best_by_group.values() for v in vs]
    cells["best_above_10pct"] = {g: f"{sum(v > 10 for v in vs)}/{len(vs)}" for g, vs in best_by_group.items()}
    cells["best_above_10pct"]["all"] = f"{sum(v > 10 for v in everything)}/{len(everything)}"
    cells["best_median"] = {g: float(np.median(vs)) for g, vs in best_by_group.items()}
    print()
    print("best t_rel above 10 %: " + ", ".join(f"{g} {v}" for g, v in cells["best_above_10pct"].items()))
    print(json.dumps(cells))


if __name__ == "__main__":
    main()
