"""The paper's protocol around the loop: which rounds are evaluated, the lr drop, random's draw,
and the per-round evaluation file each run folder keeps.

- **Budgets.** ``strategy.eval_budgets_pct`` (e.g. 9/23/38/52 %) names the budgets the paper
  reports; each maps to the round whose planned selection (``itss.u + h·r`` sequences, at most
  the pool) is nearest to it, and a budget no round comes within h/2
  sequences of fails before any work (``check_protocol``). Round 0 and the last round are always
  evaluated. Without budgets, every ``eval_every``-th round is.
- **lr drop.** With ``strategy.lr_drop_after_init`` (default) the drop ``train.lr → lr_after``
  sits at global epoch ``epochs_init``: after the initial training, so every round after the
  first trains at ``lr_after`` and the full-pool run (``epochs_full > epochs_init``) reaches it.
- **Settling each round.** With ``strategy.lr_settle_epochs`` = k, every training call ends with k
  epochs at ``lr_after`` and trains the others at ``lr``, so every round's data moves the model at
  the high lr and every evaluated model has settled (docs/results.md "Piece 13": measured, not adopted).
- **Random's draw.** Strategies that do not start from ITSS (``random_init``) draw their ``u``
  sequences, seeded, from the pool sequences of ``itss.domain`` only (the paper's 9 % set is
  "solely the initial training data from KITTI").
- **Results.** ``eval_r<round>.json`` in the run folder (``write_round_eval``): the round's budget,
  strategy, seed and one row per test sequence; ``activelo compare`` reads these files, MLflow
  mirrors them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa

from activelo_dist.errors import ConfigError

ROUND_EVAL_VERSION = 1
ROW_KEYS = ("sequence_id", "group", "t_rel", "r_rel", "rpe_t", "rpe_r", "n_segments", "n_pairs", "n_scans",
            "length_m", "error")


def planned_selected(cfg, n_pool: int, r: int) -> int:
    """Sequences selected for round r's training by the plan (u + h·r, at most the pool)."""
    return int(min(cfg.itss.u + cfg.ais.h * r, n_pool))


def budget_rounds(cfg, n_pool: int) -> dict[float, int]:
    """Each configured budget (%) → the round whose planned selection is nearest (ties: earlier)."""
    n_rounds = cfg.strategy.rounds
    pct = np.array([100.0 * planned_selected(cfg, n_pool, r) / n_pool for r in range(n_rounds + 1)])
    return {float(b): int(np.argmin(np.abs(pct - b))) for b in cfg.strategy.eval_budgets_pct}


def eval_rounds(cfg, n_pool: int, n_rounds: int) -> set[int]:
    """Rounds to evaluate for a run of ``n_rounds`` rounds (0 for the full pool and random_init)."""
    out = {0, n_rounds}
    if cfg.strategy.eval_budgets_pct:
        out |= {r for r in budget_rounds(cfg, n_pool).values() if r <= n_rounds}
    else:
        out |= {r for r in range(n_rounds + 1) if r % cfg.strategy.eval_every == 0}
    return out


def check_protocol(cfg, n_pool: int) -> None:
    """Every configured budget is some round's budget (within h/2 sequences), before any work."""
    for b, r in budget_rounds(cfg, n_pool).items():
        have = 100.0 * planned_selected(cfg, n_pool, r) / n_pool
        tol = 100.0 * 0.5 * max(cfg.ais.h, 1) / n_pool
        if abs(have - b) > tol + 1e-9:
            raise ConfigError(
                f"strategy.eval_budgets_pct: {b:g} % is not reached (nearest: round {r} at {have:.1f} % of "
                f"{n_pool} sequences with itss.u = {cfg.itss.u}, ais.h = {cfg.ais.h}, strategy.rounds = "
                f"{cfg.strategy.rounds}); change the budgets or the schedule")


def lr_drop_epoch(cfg, start_epoch: int = 0, epochs: int | None = None) -> int:
    """The global epoch of the lr drop for a training call of ``epochs`` epochs from global epoch
    ``start_epoch``: with ``strategy.lr_settle_epochs`` = k its last k epochs (``epochs`` needed),
    else ``epochs_init`` (``lr_drop_after_init``) or ``train.lr_drop_epoch``, whatever the call."""
    k = cfg.strategy.lr_settle_epochs
    if k:
        if epochs is None:
            raise ValueError("strategy.lr_settle_epochs: the drop depends on the call's epochs; pass them")
        return int(start_epoch) + int(epochs) - k
    return cfg.strategy.epochs_init if cfg.strategy.lr_drop_after_init else cfg.train.lr_drop_epoch


def draw_from_domain(catalog, domain: str, u: int, rng: np.random.Generator) -> list[str]:
    """``u`` pool sequences of ``domain``, drawn without replacement (in pool order)."""
    ids = catalog.split("pool").domain(domain).id_array()
    if len(ids) < u:
        raise ConfigError(f"itss.u = {u} but the pool has only {len(ids)} sequences of domain '{domain}' "
                          "(itss.domain) to draw the random initial set from")
    idx = np.sort(rng.choice(len(ids), size=u, replace=False))
    return ids.take(pa.array(idx, pa.int64())).to_pylist()


def _num(v):
    if v is None or isinstance(v, bool):
        return v
    if isinstance(v, (int, np.integer)):  # counts stay integers
        return int(v)
    try:
        f = float(v)
    except (TypeError, ValueError):
        return v
    return f if np.isfinite(f) else None


def round_eval_record(res: dict, strategy, seed: int, r: int, budget_pct: float, n_selected: int,
                      extra: dict | None = None) -> dict:
    """The ``eval_r<round>.json`` content from an evaluation result (``pipeline/evaluate``)."""
    rows = []
    for sid, s in sorted((res.get("sequences") or {}).items()):
        row = {k: _num(s.get(k)) for k in ROW_KEYS if k not in ("sequence_id", "group", "error")}
        row.update(sequence_id=str(sid), group=str(s.get("group") or ""), error=s.get("error"))
        rows.append({k: row.get(k) for k in ROW_KEYS})
    return {
        "version": ROUND_EVAL_VERSION,
        "strategy": strategy.name, "diagnostic": bool(strategy.diagnostic), "seed": int(seed), "round": int(r),
        "budget_pct": float(budget_pct), "n_selected": int(n_selected),
        "units": {"t_rel": "%", "r_rel": "deg/100m", "rpe_t": "m", "rpe_r": "deg"},
        "rows": rows,
        "groups": {g: {k: _num(v.get(k)) for k in ("t_rel", "r_rel", "rpe_t", "rpe_r", "n_segments", "n_pairs")}
                   for g, v in (res.get("groups") or {}).items()},
        "avg": {k: _num(v) for k, v in (res.get("avg") or {}).items()},
        **(extra or {}),
    }


def round_eval_path(run_dir: Path, r: int) -> Path:
    return Path(run_dir) / f"eval_r{int(r)}.json"


def write_round_eval(run_dir: Path, record: dict) -> Path:
    path = round_eval_path(run_dir, record["round"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record, indent=1, default=float))
    os.replace(tmp, path)
    return path
