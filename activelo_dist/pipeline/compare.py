"""`activelo compare`: read the loop runs of an MLflow experiment back and write the paper's Table I.

Per budget (the selected share of the pool at an evaluated round): each strategy per test group
(t_rel %, r_rel °/100 m; per-pair RPE where no segment is long enough), the best of each column in
bold, every strategy as mean ± std over its seeds; the full-pool run as the 100 % row; the
classical baselines the run evaluated (``evaluation.baselines``) as rows of their own. Then the
paired differences (seeds paired: same seed = same training order and augmentations) with a 95 %
confidence interval: ActiveLO − random, − SRL, − PIL per budget (at the smallest budget ActiveLO −
random is the ITSS ablation: ITSS' initial set against random initial sets), and ActiveLO at its
largest budget − the full pool. Also PNG plots of drift vs budget per strategy and of training
cost vs budget, and a cost table.
"""

from __future__ import annotations

import json
import logging
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

logger = logging.getLogger(__name__)

ORDER = ["full", "random", "srl", "pil", "activelo"]
LABEL = {"full": "Full (100%)", "random": "Random", "srl": "SRL", "pil": "PIL", "activelo": "ActiveLO"}


def load_runs(tracking_uri: str, experiment: str, kind: str = "loop") -> list[dict]:
    """Every run of the experiment of ``kind`` (loop | baseline): strategy, seed, per-step metric values."""
    from mlflow.tracking import MlflowClient

    from activelo_dist.errors import ActiveLOError

    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        names = [e.name for e in client.search_experiments()]
        raise ActiveLOError(f"MLflow ({tracking_uri}): no experiment {experiment!r}; experiments there: {names}")
    runs = client.search_runs([exp.experiment_id], filter_string=f"tags.`activelo.kind` = '{kind}'",
                              max_results=5000)
    out = []
    for run in runs:
        steps: dict[int, dict[str, float]] = defaultdict(dict)
        for key in run.data.metrics:
            for m in client.get_metric_history(run.info.run_id, key):
                steps[int(m.step)][key] = float(m.value)  # last value of a step wins
        out.append({
            "run_id": run.info.run_id,
            "strategy": run.data.tags.get("strategy", "?"),
            "seed": int(run.data.tags.get("seed", 0)),
            "status": run.info.status,
            "steps": dict(sorted(steps.items())),
        })
    return out


EVAL_KEYS = ("t_rel", "r_rel", "rpe_t", "rpe_r")


def _groups(runs: list[dict]) -> list[str]:
    """Test groups: metric prefixes that carry evaluation keys (training logs other prefixes)."""
    gs = set()
    for r in runs:
        for vals in r["steps"].values():
            for k in vals:
                g, _, name = k.partition("/")
                if name in EVAL_KEYS and g != "avg":
                    gs.add(g)
    return sorted(gs)


def _metric_kind(runs: list[dict], group: str) -> tuple[str, str]:
    """t_rel/r_rel where any run has it for the group, else per-pair RPE (short sequences)."""
    for r in runs:
        for vals in r["steps"].values():
            if f"{group}/t_rel" in vals:
                return "t_rel", "r_rel"
    return "rpe_t", "rpe_r"


def evaluated_points(run: dict) -> list[tuple[float, dict]]:
    """(budget %, metrics) for every step that carries evaluation metrics."""
    pts = []
    for _, vals in run["steps"].items():
        if any(k.startswith("avg/") for k in vals) and "budget_pct" in vals:
            pts.append((vals["budget_pct"], vals))
    return pts


def build_table(runs: list[dict]) -> dict:
    """Nested: budget → strategy → column → (mean, std, n)."""
    groups = _groups(runs)
    cols = []
    for g in groups + ["avg"]:
        kt, kr = _metric_kind(runs, g) if g != "avg" else _metric_kind(runs, groups[0]) if groups else ("t_rel", "r_rel")
        cols += [f"{g}/{kt}", f"{g}/{kr}"]
    cells: dict[int, dict[str, dict[str, list[float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for run in runs:
        for budget, vals in evaluated_points(run):
            b = round(budget)
            for c in cols:
                if c in vals:
                    cells[b][run["strategy"]][c].append(vals[c])
    table: dict[int, dict[str, dict[str, tuple[float, float, int]]]] = {}  # budget % -> strategy -> column -> (mean, std, n)
    for b in sorted(cells):
        table[b] = {}
        for s, cvals in cells[b].items():
            table[b][s] = {c: (float(np.mean(v)), float(np.std(v)), len(v)) for c, v in cvals.items()}
    return {"columns": cols, "groups": groups, "table": table}


def render_markdown(t: dict, experiment: str) -> str:
    cols, table = t["columns"], t["table"]
    head = "| Budget | Strategy | " + " | ".join(c.replace("/", " ") for c in cols) + " |"
    lines = [f"## {experiment}: drift per test group (t_rel %, r_rel °/100 m; RPE m/° where sequences are < 100 m)",
             "", head, "|" + "---|" * (len(cols) + 2)]
    for b, per in table.items():
        best = {c: min((v[c][0] for v in per.values() if c in v), default=math.nan) for c in cols}
        for s in sorted(per, key=lambda x: ORDER.index(x) if x in ORDER else 99):
            cells = []
            for c in cols:
                if c not in per[s]:
                    cells.append("–")
                    continue
                m, sd, n = per[s][c]
                txt = f"{m:.2f} ± {sd:.2f}" if n > 1 else f"{m:.2f}"
                cells.append(f"**{txt}**" if len(per) > 1 and m == best[c] else txt)
            n_seeds = max(v[2] for v in per[s].values())
            label = LABEL.get(s, s) + (f" (n={n_seeds})" if n_seeds > 1 else "")
            lines.append(f"| {b}% | {label} | " + " | ".join(cells) + " |")
    for base in t.get("baselines", []):
        cells = [f"{base['metrics'][c]:.2f}" if c in base["metrics"] else "–" for c in cols]
        lines.append(f"| – | {base['method']} (classical) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _t_quantile(df: int) -> float:
    from scipy.stats import t as student_t

    return float(student_t.ppf(0.975, df))


def paired_difference(runs: list[dict], a: str, b: str, budget_a: float, budget_b: float, column: str) -> dict | None:
    """Mean of (a − b) over the seeds both have at these budgets, with a 95 % t interval."""
    def by_seed(strategy, budget):
        out = {}
        for run in runs:
            if run["strategy"] != strategy:
                continue
            for bud, vals in evaluated_points(run):
                if round(bud) == round(budget) and column in vals:
                    out[run["seed"]] = vals[column]
        return out

    va, vb = by_seed(a, budget_a), by_seed(b, budget_b)
    seeds = sorted(set(va) & set(vb))
    if not seeds:
        return None
    d = np.array([va[k] - vb[k] for k in seeds])
    mean = float(d.mean())
    if len(d) > 1:
        half = _t_quantile(len(d) - 1) * float(d.std(ddof=1)) / math.sqrt(len(d))
    else:
        half = math.inf
    lo, hi = mean - half, mean + half
    verdict = "undecided" if lo <= 0.0 <= hi else (f"{a} better" if hi < 0 else f"{a} worse")
    return {"a": a, "b": b, "budget_a": round(budget_a), "budget_b": round(budget_b), "column": column,
            "n": len(seeds), "seeds": seeds, "mean": mean, "ci95": [lo, hi], "verdict": verdict,
            "diffs": d.tolist()}


def paired_differences(runs: list[dict], t: dict) -> list[dict]:
    """The comparisons the paper's claims rest on (lower drift is better, so a < 0 favours a)."""
    cols = [c for c in t["columns"] if c.startswith("avg/")]
    budgets = [b for b in t["table"] if b < 100]
    out = []
    for b in budgets:
        for other in ("random", "srl", "pil"):
            for c in cols:
                d = paired_difference(runs, "activelo", other, b, b, c)
                if d is not None:
                    out.append(d)
    if budgets and 100 in t["table"]:
        for c in cols:
            d = paired_difference(runs, "activelo", "full", max(budgets), 100, c)
            if d is not None:
                out.append(d)
    return out


def render_differences(diffs: list[dict]) -> str:
    if not diffs:
        return ""
    lines = ["## Paired differences (seeds paired; 95 % t interval; < 0 favours the first)", "",
             "| comparison | budget | column | n | mean | 95 % CI | verdict |", "|---|---|---|---|---|---|---|"]
    smallest = min(x["budget_a"] for x in diffs)
    for d in diffs:
        name = f"{LABEL.get(d['a'], d['a'])} − {LABEL.get(d['b'], d['b'])}"
        if d["b"] == "random" and d["budget_a"] == smallest:
            name += " (ITSS ablation)"
        budget = f"{d['budget_a']}%" + (f" vs {d['budget_b']}%" if d["budget_b"] != d["budget_a"] else "")
        lo, hi = d["ci95"]
        ci = "–" if not math.isfinite(lo) else f"[{lo:+.2f}, {hi:+.2f}]"
        lines.append(f"| {name} | {budget} | {d['column']} | {d['n']} | {d['mean']:+.2f} | {ci} | {d['verdict']} |")
    return "\n".join(lines) + "\n"


def cost_rows(runs: list[dict]) -> list[dict]:
    rows = []
    for run in runs:
        last = {}
        for vals in run["steps"].values():
            last.update(vals)
        rows.append({
            "strategy": run["strategy"], "seed": run["seed"],
            "budget_pct": last.get("budget_pct"),
            "sequence_epochs": last.get("cost_sequence_epochs"),
            "sequence_passes_scored": last.get("cost_sequence_passes_scored"),
            "paper_L_train": last.get("paper_L_train"), "paper_L_remain": last.get("paper_L_remain"),
            "paper_L_full": last.get("paper_L_full"),
            "wall_train_s": sum(v.get("wall_train_s", 0.0) for v in run["steps"].values()),
            "wall_score_s": sum(v.get("wall_score_s", 0.0) for v in run["steps"].values()),
            "wall_evaluate_s": sum(v.get("wall_evaluate_s", 0.0) for v in run["steps"].values()),
        })
    return sorted(rows, key=lambda r: (ORDER.index(r["strategy"]) if r["strategy"] in ORDER else 99, r["seed"]))


def render_costs(rows: list[dict]) -> str:
    def f(v, fmt="{:.0f}"):
        return "–" if v is None else fmt.format(v)

    lines = ["## Cost", "",
             "| Run | Budget % | sequence-epochs trained | sequence passes scored | total | paper L_train + L_remain | paper L_full | train s | score s | eval s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        total = (r["sequence_epochs"] or 0) + (r["sequence_passes_scored"] or 0)
        paper = None if r["paper_L_train"] is None else r["paper_L_train"] + (r["paper_L_remain"] or 0)
        if r["strategy"] == "full":  # the paper's formula for the full pool is L_full
            paper = r["paper_L_full"]
        lines.append(f"| {r['strategy']}-s{r['seed']} | {f(r['budget_pct'], '{:.0f}')} | {f(r['sequence_epochs'])} | "
                     f"{f(r['sequence_passes_scored'])} | {total:.0f} | {f(paper)} | {f(r['paper_L_full'])} | "
                     f"{r['wall_train_s']:.0f} | {r['wall_score_s']:.0f} | {r['wall_evaluate_s']:.0f} |")
    return "\n".join(lines) + "\n"


def plot(runs: list[dict], t: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    kt, kr = t["columns"][-2], t["columns"][-1]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for s in sorted({r["strategy"] for r in runs}, key=lambda x: ORDER.index(x) if x in ORDER else 99):
        for ax, key in zip(axes, (kt, kr), strict=True):
            xs, ms, sds = [], [], []
            for b, per in t["table"].items():
                if s in per and key in per[s]:
                    xs.append(b)
                    ms.append(per[s][key][0])
                    sds.append(per[s][key][1])
            if not xs:
                continue
            if s == "full":
                ax.axhline(ms[0], ls="--", color="k", label=LABEL[s])
            else:
                ax.errorbar(xs, ms, yerr=sds, marker="o", capsize=3, label=LABEL.get(s, s))
            ax.set_xlabel("budget (% of pool sequences)")
            ax.set_ylabel(key)
    axes[0].legend()
    fig.suptitle("Drift vs budget (average over test groups)")
    fig.tight_layout()
    p = out_dir / "drift_vs_budget.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)

    fig, ax = plt.subplots(figsize=(5, 4))
    for run in runs:
        xs, ys = [], []
        for vals in run["steps"].values():
            if "budget_pct" in vals and "cost_sequence_epochs" in vals:
                xs.append(vals["budget_pct"])
                ys.append(vals["cost_sequence_epochs"] + vals.get("cost_sequence_passes_scored", 0))
        if xs:
            ax.plot(xs, ys, marker=".", label=f"{run['strategy']}-s{run['seed']}")
    ax.set_xlabel("budget (% of pool sequences)")
    ax.set_ylabel("sequence-epochs trained + sequences scored")
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = out_dir / "cost_vs_budget.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def compare(tracking_uri: str, experiment: str, out_dir: str | Path) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = load_runs(tracking_uri, experiment)
    if not runs:
        from activelo_dist.errors import ActiveLOError

        raise ActiveLOError(f"MLflow experiment {experiment!r} has no loop runs (run 'activelo run' first)")
    t = build_table(runs)
    t["baselines"] = [{"method": b["strategy"], "metrics": b["steps"].get(0, {})}
                      for b in sorted(load_runs(tracking_uri, experiment, kind="baseline"), key=lambda b: b["strategy"])]
    diffs = paired_differences(runs, t)
    md = render_markdown(t, experiment) + "\n" + render_differences(diffs) + "\n" + render_costs(cost_rows(runs))
    (out_dir / "table.md").write_text(md)
    (out_dir / "table.json").write_text(json.dumps({"table": {str(k): v for k, v in t["table"].items()},
                                                    "columns": t["columns"], "baselines": t["baselines"],
                                                    "paired_differences": diffs, "costs": cost_rows(runs)},
                                                   indent=1))
    pngs = plot(runs, t, out_dir)
    return {"markdown": str(out_dir / "table.md"), "plots": [str(p) for p in pngs], "n_runs": len(runs), "text": md}
