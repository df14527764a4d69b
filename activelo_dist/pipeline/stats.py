"""The analysis fixed before the benchmark (config ``compare``, docs/results.md), on the tidy table.

Per comparison ``a − b`` and seed s (seeds paired):

    d_s = mean over the budgets B of [ mean over the test sequences q of log(m_a(s, b, q) / m_b(s, b', q)) ]

with m the per-sequence metric (t_rel by default), b' = ``budget_b`` or b, and only sequences
where both values are finite and > 0. d < 0 favours a; exp(mean d) − 1 is the relative change of
the metric (geometric mean over sequences and budgets). Over seeds: the mean with a 95 % t
interval and the exact two-sided sign-flip p-value (``core.stats``). A comparison whose two arms
have the same trained model at every paired seed and budget (e.g. activelo/srl/pil at the ITSS
budget) is refused: its difference is zero by construction.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from activelo_dist.core.stats import holm, min_sign_flip_p, sample_std, sign_flip_p, t_interval, tost

MIN_SEEDS_FOR_P = 6  # 2 / 2^6 = 0.031: fewer seeds cannot reach p < 0.05 with the sign-flip test


# ---------------------------------------------------------------------------------------------
# Table I
# ---------------------------------------------------------------------------------------------
def group_table(rows: list[dict]) -> dict:
    """Pooled group values over seeds: ``{columns, groups, table: budget → strategy → column →
    (mean, sample std (ddof 1), n)}``; per group t_rel/r_rel, or per-pair RPE where no run has
    t_rel for the group (sequences shorter than the shortest segment)."""
    vals: dict[int, dict[str, dict[str, dict[int, float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(dict)))
    groups = sorted({r["group"] for r in rows if r["sequence"] == "" and r["group"] not in ("avg", "")})
    has_t = {g for g in groups + ["avg"] if any(r["group"] == g and r["metric"] == "t_rel" and r["sequence"] == ""
                                              for r in rows)}
    cols = []
    for g in groups + ["avg"]:
        ref = g if g != "avg" else (groups[0] if groups else "avg")
        kt, kr = ("t_rel", "r_rel") if ref in has_t or (g == "avg" and "avg" in has_t) else ("rpe_t", "rpe_r")
        cols += [f"{g}/{kt}", f"{g}/{kr}"]
    for r in rows:
        if r["sequence"] != "" or r["budget"] is None:
            continue
        c = f"{r['group']}/{r['metric']}"
        if c in cols:
            vals[int(r["budget"])][r["strategy"]][c][int(r["seed"])] = float(r["value"])
    table: dict[int, dict[str, dict[str, tuple[float, float, int]]]] = {}
    for b in sorted(vals):
        table[b] = {}
        for s, cv in vals[b].items():
            table[b][s] = {c: (float(np.mean(list(v.values()))), sample_std(list(v.values())), len(v))
                           for c, v in cv.items()}
    return {"columns": cols, "groups": groups, "table": table}


def sequence_table(rows: list[dict], metric: str = "t_rel") -> dict:
    """Per test sequence: budget → strategy → sequence → (mean, sample std, n) over seeds, and
    sequence → group."""
    vals: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    group_of: dict[str, str] = {}
    for r in rows:
        if r["sequence"] == "" or r["metric"] != metric or r["budget"] is None:
            continue
        vals[int(r["budget"])][r["strategy"]][r["sequence"]].append(float(r["value"]))
        group_of[r["sequence"]] = r["group"]
    out = {b: {s: {q: (float(np.mean(v)), sample_std(v), len(v)) for q, v in per.items()}
               for s, per in vals[b].items()} for b in sorted(vals)}
    return {"table": out, "group_of": group_of}


# ---------------------------------------------------------------------------------------------
# comparisons
# ---------------------------------------------------------------------------------------------
def _index(rows: list[dict], metric: str) -> tuple[dict, dict]:
    """(strategy, seed, budget) → {sequence: value} and (strategy, seed, budget) → model key."""
    vals: dict = defaultdict(dict)
    model: dict = {}
    for r in rows:
        if r["budget"] is None:
            continue
        k = (r["strategy"], int(r["seed"]), int(r["budget"]))
        if r["model"]:
            model[k] = r["model"]
        if r["sequence"] != "" and r["metric"] == metric and r["group"] != "avg":
            vals[k][r["sequence"]] = float(r["value"])
    return vals, model


def per_seed_log_ratio(rows: list[dict], a: str, b: str, budgets: list[int], budget_b: int | None = None,
                       metric: str = "t_rel") -> dict:
    """Per seed: the mean over ``budgets`` of the mean over sequences of log(m_a / m_b).

    Returns ``{seeds, d, n_sequences, shared_model}``; a seed enters only when both arms have
    per-sequence values at every budget. ``shared_model``: both arms had the same model at every
    paired seed and budget (a difference zero by construction)."""
    vals, model = _index(rows, metric)
    seeds_a = {k[1] for k in vals if k[0] == a}
    seeds, d, n_seq, shared = [], [], [], []
    for s in sorted(seeds_a):
        per_budget, counts, same = [], [], []
        for bud in budgets:
            va, vb = vals.get((a, s, bud)), vals.get((b, s, budget_b if budget_b is not None else bud))
            if not va or not vb:
                break
            common = [q for q in sorted(set(va) & set(vb)) if va[q] > 0 and vb[q] > 0]
            if not common:
                break
            per_budget.append(float(np.mean([math.log(va[q] / vb[q]) for q in common])))
            counts.append(len(common))
            ma, mb = model.get((a, s, bud)), model.get((b, s, budget_b if budget_b is not None else bud))
            same.append(ma is not None and ma == mb)
        else:
            seeds.append(s)
            d.append(float(np.mean(per_budget)))
            n_seq.append(int(min(counts)))
            shared.append(all(same))
    return {"seeds": seeds, "d": d, "n_sequences": n_seq, "shared_model": bool(seeds) and all(shared)}


def analyse(rows: list[dict], a: str, b: str, budgets: list[int], budget_b: int | None = None,
            metric: str = "t_rel", alpha: float = 0.05) -> dict:
    """One comparison: per-seed values, mean, 95 % t interval, sign-flip p, and its status.

    status: ``no data`` (no seed with per-sequence values of both arms), ``shared model``
    (refused: the same model by construction), ``n < 6`` (p reported, but it cannot reach 0.05),
    ``ok``. ``decided``: status ok and p < alpha."""
    ps = per_seed_log_ratio(rows, a, b, budgets, budget_b, metric)
    n = len(ps["d"])
    out = {"a": a, "b": b, "budgets": list(budgets), "budget_b": budget_b, "metric": metric, "n": n,
           "seeds": ps["seeds"], "d": ps["d"], "n_sequences": ps["n_sequences"], "stat": "mean log ratio",
           "ci": "95 % Student-t over seeds", "test": "exact two-sided sign-flip"}
    if n == 0:
        return {**out, "status": "no data", "mean": math.nan, "ci95": [math.nan, math.nan], "p": 1.0,
                "decided": False}
    if ps["shared_model"]:
        return {**out, "status": "shared model", "mean": math.nan, "ci95": [math.nan, math.nan], "p": 1.0,
                "decided": False}
    mean, lo, hi = t_interval(ps["d"])
    p = sign_flip_p(ps["d"])
    status = "ok" if n >= MIN_SEEDS_FOR_P else f"n < {MIN_SEEDS_FOR_P}"
    return {**out, "status": status, "mean": mean, "ci95": [lo, hi], "p": p, "p_min": min_sign_flip_p(n),
            "ratio": math.exp(mean), "ratio_ci95": [math.exp(lo), math.exp(hi)],
            "decided": status == "ok" and p < alpha}


def analysis(rows: list[dict], cc) -> dict:
    """The configured analysis (``config.CompareConfig``): primary, Holm-adjusted secondaries, TOST."""
    primary = analyse(rows, cc.primary.a, cc.primary.b, cc.primary.budgets, cc.primary.budget_b, cc.metric, cc.alpha)
    secondary = [analyse(rows, c.a, c.b, c.budgets, c.budget_b, cc.metric, cc.alpha) for c in cc.secondary]
    # the whole configured family; a comparison without data or refused counts with p = 1 (conservative)
    adj = holm([s["p"] if s["status"] in ("ok", f"n < {MIN_SEEDS_FOR_P}") else 1.0 for s in secondary]) if secondary else []
    for s, p_adj in zip(secondary, adj, strict=True):
        s["p_holm"] = p_adj
        s["decided"] = s["status"] == "ok" and p_adj < cc.alpha
    e = cc.equivalence
    eq = analyse(rows, e.a, e.b, e.budgets, e.budget_b, cc.metric, cc.alpha)
    margin = math.log1p(cc.equivalence_margin)
    if eq["status"] in ("ok", f"n < {MIN_SEEDS_FOR_P}"):
        eq["tost"] = tost(eq["d"], margin, cc.alpha)
        eq["equivalent"] = eq["tost"]["equivalent"]
    else:
        eq["equivalent"] = False
    eq["margin_ratio"] = [1.0 / (1.0 + cc.equivalence_margin), 1.0 + cc.equivalence_margin]
    return {"primary": primary, "secondary": secondary, "equivalence": eq, "alpha": cc.alpha, "metric": cc.metric}
