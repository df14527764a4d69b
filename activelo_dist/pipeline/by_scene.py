"""Evaluation results side by side, split by scene type: ``activelo compare --by-scene``.

Inputs are evaluation JSONs as ``activelo evaluate`` / ``activelo baseline`` / a run's
``eval_roundNN/evaluation.json`` write them (``method``, ``groups``, ``avg``, ``sequences``), and
the catalog naming each sequence's ``scene`` (urban / suburban / open; synthetic pools carry it).

Three tables, and the figures as one JSON object:

1. per method: t_rel / r_rel per test group and Avg, as the JSONs have them;
2. per method: the same over three kinds of sequence (urban + suburban clear, urban + suburban
   snow, open snow), the segment-weighted mean of the sequences (a sequence counts with its number
   of KITTI segments, at least 1), with the number of sequences;
3. per sequence: every method's t_rel, the best in bold; then the share of sequences whose best
   t_rel is above 10 % (overall and per group) and the median best t_rel per group: how observable
   the test set is for the methods compared.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from activelo_dist.errors import DataError

KINDS = (("urban+suburban, clear", False, False), ("urban+suburban, snow", True, False), ("open, snow", True, True))


def read_result(path: str | Path, label: str | None = None) -> dict:
    """One evaluation JSON; DataError naming the file when it is not one."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable evaluation JSON ({exc})") from None
    if not isinstance(obj, dict) or not all(k in obj for k in ("method", "groups", "avg", "sequences")):
        raise DataError(f"{path}: not an evaluation JSON (needs method, groups, avg, sequences)")
    return {**obj, "method": label or str(obj["method"]), "_path": str(path)}


def scene_table(catalog: str | Path) -> dict[str, dict]:
    """``{sequence_id: {"scene", "weather", "snow_rate"}}``; DataError when the catalog has no scene column."""
    from activelo_dist.data.catalog import read_catalog

    table = read_catalog(catalog)
    if "scene" not in table.column_names:
        raise DataError(f"{catalog}: no 'scene' column (the by-scene table needs a synthetic pool's catalog)")
    return {r["sequence_id"]: {"scene": r["scene"], "weather": r["weather"], "snow_rate": r["snow_rate"] or 0.0}
            for r in table.select(["sequence_id", "scene", "weather", "snow_rate"]).to_pylist()}


def _weighted(seqs: list[dict], key: str) -> float:
    w = np.array([max(1, s.get("n_segments") or 0) for s in seqs], float)
    v = np.array([np.nan if s.get(key) is None else s[key] for s in seqs], float)
    ok = np.isfinite(v)
    return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")


def by_scene(results: list[dict], scenes: dict[str, dict]) -> tuple[str, dict]:
    """The three markdown tables and the figures ``{method: {group or kind: t_rel}, "best_above_10pct": …}``."""
    if not results:
        raise DataError("compare --by-scene: no evaluation JSONs to compare")
    missing = sorted({sid for r in results for sid in r["sequences"] if sid not in scenes})
    if missing:
        raise DataError(f"compare --by-scene: sequences {missing[:5]} of {results[0]['_path']} are not in the catalog")
    groups = list(results[0]["groups"])
    cells: dict = {}
    lines = ["| method | " + " | ".join(groups) + " | Avg |", "|---|" + "---|" * (len(groups) + 1)]
    for r in results:
        cells[r["method"]] = {g: r["groups"].get(g, {}).get("t_rel") for g in groups} | {"Avg": r["avg"].get("t_rel")}
        lines.append(f"| {r['method']} | " + " | ".join(
            _pair(r["groups"].get(g, {})) for g in groups) + f" | {_pair(r['avg'])} |")
    lines += ["", "| method | " + " | ".join(k for k, _, _ in KINDS) + " |", "|---|" + "---|" * len(KINDS)]
    for r in results:
        seqs = [{**s, "sequence_id": sid} for sid, s in r["sequences"].items() if s.get("error") is None]
        vals = []
        for name, snow, open_road in KINDS:
            sel = [s for s in seqs if (scenes[s["sequence_id"]]["weather"] != "clear") == snow
                   and (scenes[s["sequence_id"]]["scene"] == "open") == open_road]
            t, rr = _weighted(sel, "t_rel"), _weighted(sel, "r_rel")
            cells[r["method"]][name] = None if not np.isfinite(t) else t
            vals.append(f"{_num(t)} / {_num(rr)} ({len(sel)})")
        lines.append(f"| {r['method']} | " + " | ".join(vals) + " |")
    lines += ["", "| sequence | group | scene | snow (mm/h) | " + " | ".join(r["method"] for r in results) + " |",
              "|---|---|---|---|" + "---|" * len(results)]
    best_by_group: dict[str, list[float]] = {}
    for sid, s0 in results[0]["sequences"].items():
        raw = [r["sequences"].get(sid, {}).get("t_rel") for r in results]
        tvals: list[float] = [np.nan if v is None else float(v) for v in raw]
        cells_txt = [_num(v) for v in tvals]
        if np.isfinite(tvals).any():
            best = int(np.nanargmin(tvals))
            best_by_group.setdefault(str(s0.get("group", "")), []).append(tvals[best])
            cells_txt[best] = f"**{cells_txt[best]}**"
        sc = scenes[sid]
        lines.append(f"| {sid} | {s0.get('group', '')} | {sc['scene']} | {sc['snow_rate']:.2f} | "
                     + " | ".join(cells_txt) + " |")
    everything = [v for vs in best_by_group.values() for v in vs]
    cells["best_above_10pct"] = {g: f"{sum(v > 10 for v in vs)}/{len(vs)}" for g, vs in best_by_group.items()}
    cells["best_above_10pct"]["all"] = f"{sum(v > 10 for v in everything)}/{len(everything)}"
    cells["best_median"] = {g: float(np.median(vs)) for g, vs in best_by_group.items()}
    lines += ["", "best t_rel above 10 %: " + ", ".join(f"{g} {v}" for g, v in cells["best_above_10pct"].items())]
    return "\n".join(lines), cells


def _num(v: float) -> str:
    return f"{v:.2f}" if np.isfinite(v) else "-"


def _pair(row: dict) -> str:
    t, r = row.get("t_rel"), row.get("r_rel")
    return "-" if t is None or r is None else f"{t:.2f} / {r:.2f}"


def default_inputs(runs_dir: Path, baselines_dir: Path) -> list[tuple[Path, str | None]]:
    """The classical baselines' JSONs, then each run folder's last evaluation (labelled by the folder)."""
    out: list[tuple[Path, str | None]] = []
    if baselines_dir.is_dir():
        for p in sorted(baselines_dir.glob("*.json")):
            try:
                obj = json.loads(p.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(obj, dict) and "method" in obj and "sequences" in obj:
                out.append((p, None))
    if runs_dir.is_dir():
        for run in sorted(d for d in runs_dir.iterdir() if (d / "state.json").is_file()):
            evals = sorted(run.glob("eval_round*/evaluation.json"))
            if evals:
                out.append((evals[-1], run.name))
    return out


def catalog_of(results: list[dict]) -> str:
    """The catalog the first result was evaluated on (its ``catalog`` field)."""
    cat = results[0].get("catalog") if results else None
    if not cat:
        raise DataError(f"{results[0]['_path'] if results else 'compare --by-scene'}: names no catalog; pass --catalog")
    return str(cat)


__all__ = ["by_scene", "catalog_of", "default_inputs", "read_result", "scene_table"]
