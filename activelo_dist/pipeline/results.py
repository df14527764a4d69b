"""The benchmark's results as one tidy table, read from the run folders (MLflow is a mirror).

One row per (run, round, group, sequence, metric): ``run, strategy, seed, round, budget, model,
group, sequence, metric, value``. ``budget`` is the selected share of the pool in whole percent;
``model`` identifies the trained model (the driver's training key; "" when unknown), so arms that
share a model by construction can be told; ``sequence`` is "" for a group's pooled value (the
devkit's pooling over the group's segments) and group "avg" is the paper's Avg column.

Sources:

- a run folder ``<strategy>-s<seed>/`` with ``state.json`` (``pipeline.state.RunState``) and, per
  evaluated round, ``eval_r<round>.json`` or today's ``eval_round<NN>/evaluation.json`` (or, for an
  evaluation shared between arms, ``shared_training/eval-<training key>-*/done.json`` of the
  storage root). ``read_eval_file`` is the one place that knows those layouts;
- classical baselines: evaluation JSON files (``<root>/baselines/<method>-<key>.json``);
- an MLflow experiment (group-level values only: no per-sequence rows).

Every source goes through ``dedupe``: one (strategy, seed) is one run, whatever the number of
folders or MLflow runs that hold it.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from activelo_dist.errors import ActiveLOError, DataError

logger = logging.getLogger(__name__)

TIDY_COLUMNS = ("run", "strategy", "seed", "round", "budget", "model", "group", "sequence", "metric", "value")
SEQUENCE_METRICS = ("t_rel", "r_rel", "rpe_t", "rpe_r", "n_segments", "n_pairs", "length_m")
GROUP_METRICS = ("t_rel", "r_rel", "rpe_t", "rpe_r")
_EVAL_NEW = re.compile(r"^eval_r(\d+)\.json$")
_EVAL_OLD = re.compile(r"^eval_round(\d+)$")
_RUN_NAME = re.compile(r"^.+-s\d+$")  # <strategy>-s<seed> (pipeline.state.run_name)


@dataclass
class RunRecord:
    """One run (strategy × seed): its tidy rows and its costs."""

    strategy: str
    seed: int
    run: str
    source: str
    rows: list[dict] = field(default_factory=list)
    costs: dict = field(default_factory=dict)
    finished: bool = True
    kind: str = "loop"  # loop | baseline

    def key(self) -> tuple[str, int]:
        return self.strategy, self.seed


def _num(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _row(rec: RunRecord, r: int, budget: int | None, model: str, group: str, sequence: str, metric: str, value) -> dict:
    return {"run": rec.run, "strategy": rec.strategy, "seed": rec.seed, "round": r, "budget": budget,
            "model": model, "group": group, "sequence": sequence, "metric": metric, "value": value}


# ---------------------------------------------------------------------------------------------
# evaluation files (the one place that knows their layouts)
# ---------------------------------------------------------------------------------------------
def read_eval_file(path: Path) -> dict:
    """An evaluation file of either layout → ``{round?, budget_pct?, sequences: [row], groups, avg}``.

    ``eval_r<round>.json`` (``pipeline/protocol.round_eval_record``): ``rows`` a list of rows
    (sequence_id, group, t_rel, …) beside round, budget_pct, strategy, seed; ``evaluation.json`` / ``done.json`` (pipeline/evaluate.py):
    ``sequences`` a dict id → row. ``groups`` / ``avg`` where the file has them."""
    try:
        obj = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a readable evaluation JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise DataError(f"{path}: expected a JSON object with 'sequences'")
    seqs = obj.get("rows") if "rows" in obj else (obj.get("sequences") or [])
    if isinstance(seqs, dict):
        seqs = [{"sequence_id": k, **v} for k, v in seqs.items()]
    if not isinstance(seqs, list) or not all(isinstance(s, dict) and "sequence_id" in s for s in seqs):
        raise DataError(f"{path}: 'rows' must be a list of rows with sequence_id ('sequences': or a dict id → row)")
    return {"round": obj.get("round"), "budget_pct": obj.get("budget_pct"), "sequences": seqs,
            "groups": obj.get("groups") or {}, "avg": obj.get("avg") or {}}


def _same_value(groups: dict, name: str, v) -> bool:
    """Whether the pooled value ``name`` ("<group>/<metric>") of ``groups`` is ``v``."""
    g, _, k = name.partition("/")
    found, want = _num((groups.get(g) or {}).get(k)), _num(v)
    return found is not None and want is not None and abs(found - want) < 1e-9


def _shared_eval(run_dir: Path, key: str, metrics: dict) -> Path | None:
    """Today's shared evaluation of training ``key``: the folder of the storage root whose pooled
    group values are the round's (several evaluation settings may have left one each)."""
    hits: list[Path] = []
    for base in (run_dir.parent, run_dir.parent.parent.parent):
        hits += sorted((base / "shared_training").glob(f"eval-{key}-*/done.json"))
    for p in hits:
        try:
            groups = read_eval_file(p)["groups"]
        except DataError:
            continue
        if all(_same_value(groups, k, v) for k, v in metrics.items() if "/" in k and not k.startswith("avg/")):
            return p
    return None


def _eval_files(run_dir: Path, state: dict) -> dict[int, Path]:
    """Round → evaluation file of a run folder (new layout first, then today's)."""
    out: dict[int, Path] = {}
    for p in sorted(run_dir.iterdir()):
        m = _EVAL_NEW.match(p.name)
        if m and p.is_file():
            out[int(m.group(1))] = p
    for p in sorted(run_dir.iterdir()):
        m = _EVAL_OLD.match(p.name)
        if m and int(m.group(1)) not in out and (p / "evaluation.json").is_file():
            out[int(m.group(1))] = p / "evaluation.json"
    for rec in state.get("rounds", []):
        r = int(rec.get("round", -1))
        if r in out or not rec.get("metrics") or not rec.get("training_key"):
            continue
        shared = _shared_eval(run_dir, str(rec["training_key"]), rec["metrics"])
        if shared is not None:
            out[r] = shared
    return out


# ---------------------------------------------------------------------------------------------
# readers
# ---------------------------------------------------------------------------------------------
def read_run_folder(run_dir: str | Path) -> RunRecord:
    """One run folder → its record (tidy rows of every evaluated round, costs)."""
    run_dir = Path(run_dir)
    state_path = run_dir / "state.json"
    try:
        state = json.loads(state_path.read_text())
        strategy, seed = str(state["strategy"]), int(state["seed"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{state_path}: not a run state ({type(exc).__name__}: {exc})") from None
    rec = RunRecord(strategy, seed, run_dir.name, str(run_dir), costs=dict(state.get("costs") or {}),
                    finished=bool(state.get("finished", False)))
    rounds = {int(r.get("round", i)): r for i, r in enumerate(state.get("rounds", []))}
    files = _eval_files(run_dir, state)
    wall = {"train": 0.0, "score": 0.0, "evaluate": 0.0}
    for r in rounds.values():
        for k in wall:
            wall[k] += float((r.get("wall_s") or {}).get(k, 0.0) or 0.0)
    rec.costs.update({f"wall_{k}_s": v for k, v in wall.items()})
    if rounds:
        last = rounds[max(rounds)]
        rec.costs["budget_pct"] = last.get("budget_pct")
        rec.costs.update(_paper_costs(run_dir, state, max(rounds)))
    for r in sorted(set(rounds) | set(files)):
        info = rounds.get(r, {})
        ev = read_eval_file(files[r]) if r in files else None
        pct = _num(info.get("budget_pct")) if info.get("budget_pct") is not None else _num((ev or {}).get("budget_pct"))
        metrics = info.get("metrics") or {}
        if ev is None and not metrics:
            continue  # a round that was not evaluated
        budget = None if pct is None else int(round(pct))
        model = str(info.get("training_key") or "")
        seen: set[tuple[str, str]] = set()
        if ev is not None:
            for g, vals in ev["groups"].items():
                for k in GROUP_METRICS:
                    if _num(vals.get(k)) is not None:
                        rec.rows.append(_row(rec, r, budget, model, g, "", k, _num(vals[k])))
                        seen.add((g, k))
            for k in GROUP_METRICS:
                if _num(ev["avg"].get(k)) is not None:
                    rec.rows.append(_row(rec, r, budget, model, "avg", "", k, _num(ev["avg"][k])))
                    seen.add(("avg", k))
            for s in ev["sequences"]:
                for k in SEQUENCE_METRICS:
                    v = _num(s.get(k))
                    if v is not None:
                        rec.rows.append(_row(rec, r, budget, model, str(s.get("group") or ""), str(s["sequence_id"]), k, v))
        for name, v in metrics.items():  # the state's pooled values where the file had none
            g, _, k = name.partition("/")
            if k in GROUP_METRICS and (g, k) not in seen and _num(v) is not None:
                rec.rows.append(_row(rec, r, budget, model, g, "", k, _num(v)))
    return rec


def _paper_costs(run_dir: Path, state: dict, r: int) -> dict:
    """The paper's L_train, L_remain and L_full at the run's last round, as the driver logs them
    (``ActiveLoop._cost_metrics``), from the run's ``config.yaml`` and its state; {} without the
    config."""
    import yaml

    from activelo_dist.core.ais import cost_full, cost_remain, cost_train

    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
        sc, h = cfg.get("strategy") or {}, int((cfg.get("ais") or {}).get("h", 0))
        e_init, e_round, e_full = int(sc["epochs_init"]), int(sc["epochs_round"]), int(sc["epochs_full"])
        rec = state["rounds"][r]
        n_pool = int(round(100.0 * int(rec["n_selected"]) / float(rec["budget_pct"])))
    except (OSError, ValueError, KeyError, TypeError, IndexError, ZeroDivisionError, yaml.YAMLError):
        return {}
    n_init = sum(1 for s in state.get("selected", []) if int(s.get("round", -1)) == 0)
    out = {"paper_L_full": cost_full(n_pool, e_full)}
    if r > 0:
        out.update(paper_L_train=cost_train(n_init, h, r - 1, e_init, e_round),
                   paper_L_remain=cost_remain(n_pool, n_init, h, r - 1))
    else:
        out.update(paper_L_train=n_init * e_init, paper_L_remain=0)
    return out


def read_run_folders(root: str | Path) -> list[RunRecord]:
    """Every run folder (a folder holding ``state.json``) at or below ``root``, deduplicated."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: no such folder of runs")
    states = sorted(p for p in root.rglob("state.json") if _RUN_NAME.match(p.parent.name))
    recs = [read_run_folder(p.parent) for p in states if "shared_training" not in p.parts]
    if not recs:
        raise DataError(f"{root}: no run folder (<strategy>-s<seed>/state.json) found")
    return dedupe(recs)


def read_baselines(folder: str | Path) -> list[RunRecord]:
    """Classical baselines: every evaluation JSON in ``folder`` with a ``method`` (one row set each)."""
    out: list[RunRecord] = []
    folder = Path(folder)
    if not folder.is_dir():
        return out
    for p in sorted(folder.glob("*.json")):
        try:
            obj = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if not isinstance(obj, dict) or "method" not in obj or "groups" not in obj:
            continue
        rec = RunRecord(str(obj["method"]), 0, p.stem, str(p), kind="baseline")
        rec.costs["_start_time"] = p.stat().st_mtime
        ev = read_eval_file(p)
        for g, vals in ev["groups"].items():
            for k in GROUP_METRICS:
                if _num(vals.get(k)) is not None:
                    rec.rows.append(_row(rec, 0, None, "", g, "", k, _num(vals[k])))
        for k in GROUP_METRICS:
            if _num(ev["avg"].get(k)) is not None:
                rec.rows.append(_row(rec, 0, None, "", "avg", "", k, _num(ev["avg"][k])))
        out.append(rec)
    return dedupe(out, prefer_latest=True)  # several evaluation settings: the newest file of a method


def records_from_mlflow(runs: list[dict]) -> list[RunRecord]:
    """``compare.load_runs`` output → records (pooled group values only), deduplicated."""
    out = []
    for run in runs:
        rec = RunRecord(run["strategy"], int(run["seed"]), f"{run['strategy']}-s{run['seed']}",
                        f"mlflow:{run.get('run_id', '?')}", finished=run.get("status") == "FINISHED",
                        kind=run.get("kind", "loop"))
        rec.costs["_start_time"] = run.get("start_time") or 0
        last: dict = {}
        for step, vals in run["steps"].items():
            last.update(vals)
            pct = _num(vals.get("budget_pct"))
            if rec.kind == "loop" and (pct is None or not any(k.startswith("avg/") for k in vals)):
                continue
            budget = None if pct is None else int(round(pct))
            for name, v in vals.items():
                g, _, k = name.partition("/")
                if k in GROUP_METRICS and _num(v) is not None:
                    rec.rows.append(_row(rec, int(step), budget, "", g, "", k, _num(v)))
        rec.costs.update({
            "budget_pct": last.get("budget_pct"), "sequence_epochs": last.get("cost_sequence_epochs"),
            "sequence_passes_scored": last.get("cost_sequence_passes_scored"),
            "paper_L_train": last.get("paper_L_train"), "paper_L_remain": last.get("paper_L_remain"),
            "paper_L_full": last.get("paper_L_full"),
            **{f"wall_{k}_s": sum(v.get(f"wall_{k}_s", 0.0) for v in run["steps"].values())
               for k in ("train", "score", "evaluate")}})
        out.append(rec)
    return dedupe(out, prefer_latest=True)


def _values(rec: RunRecord) -> list[tuple]:
    return sorted((r["round"], r["group"], r["sequence"], r["metric"], round(r["value"], 9)) for r in rec.rows)


def dedupe(recs: list[RunRecord], prefer_latest: bool = False) -> list[RunRecord]:
    """One record per (kind, strategy, seed). Copies with the same values count once; copies that
    differ are an error naming both (``prefer_latest``: MLflow, where a repeated or concurrent run
    leaves several runs of one name: the finished, latest one is kept, with a warning)."""
    by_key: dict[tuple, RunRecord] = {}
    for rec in recs:
        k = (rec.kind, *rec.key())
        old = by_key.get(k)
        if old is None:
            by_key[k] = rec
            continue
        if _values(old) == _values(rec):
            logger.warning("%s: same run as %s (%s-s%d), counted once", rec.source, old.source, rec.strategy, rec.seed)
            continue
        if not prefer_latest:
            raise ActiveLOError(f"{old.source} and {rec.source}: two different results for {rec.strategy} seed "
                                f"{rec.seed}; keep one of them (a run is counted once)")
        keep = max((old, rec), key=lambda x: (x.finished, x.costs.get("_start_time", 0)))
        logger.warning("%s-s%d: several results (%s, %s); keeping %s (finished, latest)", rec.strategy, rec.seed,
                       old.source, rec.source, keep.source)
        by_key[k] = keep
    return list(by_key.values())


def tidy_rows(recs: list[RunRecord]) -> list[dict]:
    return [row for rec in recs for row in rec.rows]


def write_tidy(rows: list[dict], out_dir: Path) -> list[Path]:
    """``tidy.csv`` and ``tidy.parquet`` (the same rows) in ``out_dir``, each written atomically."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    from activelo_dist.data.outputs import atomic_write_bytes, atomic_write_text

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(TIDY_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r[k] is None else r[k]) for k in TIDY_COLUMNS})
    csv_path = out_dir / "tidy.csv"
    atomic_write_text(csv_path, buf.getvalue())
    schema = pa.schema([("run", pa.string()), ("strategy", pa.string()), ("seed", pa.int64()), ("round", pa.int64()),
                        ("budget", pa.int64()), ("model", pa.string()), ("group", pa.string()),
                        ("sequence", pa.string()), ("metric", pa.string()), ("value", pa.float64())])
    table = pa.Table.from_pylist([{k: r[k] for k in TIDY_COLUMNS} for r in rows], schema=schema)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    pq_path = out_dir / "tidy.parquet"
    atomic_write_bytes(pq_path, sink.getvalue().to_pybytes())
    return [csv_path, pq_path]
