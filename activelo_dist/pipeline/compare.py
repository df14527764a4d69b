"""`activelo compare`: the paper's Table I and the pre-stated analysis, from the run folders.

The source is the run folders (``pipeline.results``: one tidy table of strategy, seed, round,
budget, group, sequence, metric, value); an MLflow experiment, the runs' mirror, can stand in
for them with group-level values only. A (strategy, seed) is one run however many folders or
MLflow runs hold it.

Per budget (the selected share of the pool at an evaluated round): each strategy per test group
(t_rel %, r_rel °/100 m; per-pair RPE where no segment is long enough), the best of each column in
bold, every strategy as mean ± sample std (ddof 1) over its seeds; the full-pool run as the 100 %
row; the classical baselines as rows of their own. Then the analysis fixed in the config's
``compare`` section (``pipeline.stats``): the primary endpoint, the Holm-adjusted secondary
comparisons and the equivalence test with the full pool, on per-sequence values; per-sequence
tables; a cost table; PNG plots of drift vs budget and of training cost vs budget.
"""

from __future__ import annotations

import json
import logging
import math
from collections import defaultdict
from pathlib import Path

logger = logging.getLogger(__name__)

ORDER = ["full", "random", "random_init", "srl", "pil", "activelo", "oracle", "oracle_reducible", "oracle_rotation", "oracle_gain", "oracle_gain_log", "snow_first", "anti"]
LABEL = {"full": "Full (100%)", "random": "Random", "random_init": "Random init (ITSS ablation)", "srl": "SRL",
         "pil": "PIL", "activelo": "ActiveLO", "oracle": "Oracle (diagnostic: ground truth)",
         "oracle_reducible": "Oracle, reducible error (diagnostic: ground truth)",
         "oracle_rotation": "Oracle, rotation error (diagnostic: ground truth)",
         "oracle_gain": "Oracle, val-gradient gain (diagnostic: ground truth)",
         "oracle_gain_log": "Oracle, val-gradient gain on the log endpoint (diagnostic: ground truth)",
         "snow_first": "Snow first (diagnostic: the generator's snow rate)",
         "anti": "Anti (diagnostic: lowest scores)"}


def _order(s: str) -> int:
    return ORDER.index(s) if s in ORDER else 99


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
            "start_time": run.info.start_time,
            "kind": kind,
            "steps": dict(sorted(steps.items())),
        })
    return out


def build_table(runs: list[dict]) -> dict:
    """Table I from MLflow runs (``load_runs``): budget → strategy → column → (mean, sample std, n)."""
    from activelo_dist.pipeline.results import records_from_mlflow, tidy_rows
    from activelo_dist.pipeline.stats import group_table

    return group_table(tidy_rows(records_from_mlflow(runs)))


def render_markdown(t: dict, experiment: str) -> str:
    cols, table = t["columns"], t["table"]
    head = "| Budget | Strategy | " + " | ".join(c.replace("/", " ") for c in cols) + " |"
    lines = [f"## {experiment}: drift per test group (t_rel %, r_rel °/100 m; RPE m/° where sequences are < 100 m)",
             "", "Each cell: mean ± sample standard deviation (ddof 1) over the n seeds of the row; "
             "bold: the lowest mean of the column at that budget. Rows marked diagnostic use ground truth or the generator's metadata.",
             "", head, "|" + "---|" * (len(cols) + 2)]
    for b, per in table.items():
        best = {c: min((v[c][0] for v in per.values() if c in v), default=math.nan) for c in cols}
        for s in sorted(per, key=_order):
            cells = []
            for c in cols:
                if c not in per[s]:
                    cells.append("–")
                    continue
                m, sd, n = per[s][c]
                txt = f"{m:.2f} ± {sd:.2f}" if n > 1 else f"{m:.2f}"
                cells.append(f"**{txt}**" if len(per) > 1 and m == best[c] else txt)
            n_seeds = max(v[2] for v in per[s].values())
            label = LABEL.get(s, s) + f" (n={n_seeds})"
            lines.append(f"| {b}% | {label} | " + " | ".join(cells) + " |")
    for base in t.get("baselines", []):
        cells = [f"{base['metrics'][c]:.2f}" if c in base["metrics"] else "–" for c in cols]
        lines.append(f"| – | {base['method']} (classical) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def render_sequences(st: dict, metric: str, strategies: list[str] | None = None) -> str:
    """Per test sequence, per budget: mean ± sample std of ``metric`` over seeds per strategy."""
    if not st["table"]:
        return ""
    lines = [f"## Per test sequence ({metric}; mean ± sample std over seeds)", ""]
    for b, per in st["table"].items():
        strat = [s for s in sorted(per, key=_order) if strategies is None or s in strategies]
        if not strat:
            continue
        seqs = sorted({q for s in strat for q in per[s]}, key=lambda q: (st["group_of"].get(q, ""), q))
        lines += [f"**{b} %**", "", "| sequence | group | " + " | ".join(LABEL.get(s, s) for s in strat) + " |",
                  "|---|---|" + "---|" * len(strat)]
        for q in seqs:
            cells = []
            for s in strat:
                if q not in per[s]:
                    cells.append("–")
                    continue
                m, sd, n = per[s][q]
                cells.append(f"{m:.2f} ± {sd:.2f}" if n > 1 else f"{m:.2f}")
            lines.append(f"| {q} | {st['group_of'].get(q, '')} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines) + "\n"


def _cmp_name(c: dict) -> str:
    name = f"{LABEL.get(c['a'], c['a'])} − {LABEL.get(c['b'], c['b'])}"
    at = "/".join(str(b) for b in c["budgets"]) + " %"
    if c.get("budget_b") is not None:
        at += f" vs {c['budget_b']} %"
    return f"{name} @ {at}"


def _pct(x: float) -> str:
    return "–" if not math.isfinite(x) else f"{100.0 * (x - 1.0):+.1f} %"


def render_analysis(an: dict) -> str:
    """The primary endpoint, the Holm-adjusted secondaries and the equivalence test."""
    m = an["metric"]
    lines = [f"## Analysis (per-sequence {m}; d = per-seed mean log ratio, < 0 favours the first arm)", "",
             "Effect: exp(mean d) − 1, the change of the geometric-mean " + m + "; 95 % Student-t interval over "
             "seeds; p: exact two-sided sign-flip test over seeds (n < 6 cannot reach p < 0.05: its smallest "
             f"p is 2/2^n). Secondary p Holm-adjusted over the whole configured family. α = {an['alpha']}.", "",
             "| comparison | role | n seeds | sequences | mean d | effect | 95 % CI of effect | p | p (Holm) | status |",
             "|---|---|---|---|---|---|---|---|---|---|"]

    def line(c: dict, role: str) -> str:
        if c["status"] in ("no data", "shared model"):
            why = "no data" if c["status"] == "no data" else "refused: same model by construction"
            return f"| {_cmp_name(c)} | {role} | {c['n']} | – | – | – | – | – | – | {why} |"
        lo, hi = c["ratio_ci95"]
        ci = "–" if not math.isfinite(lo) else f"[{_pct(lo)}, {_pct(hi)}]"
        holm_p = f"{c['p_holm']:.3f}" if "p_holm" in c else "–"
        verdict = ("decided" if c["decided"] else "undecided") if c["status"] == "ok" else \
            f"not decidable (n = {c['n']} < 6, min p {c['p_min']:.3f})"
        nseq = f"{min(c['n_sequences'])}" if c["n_sequences"] else "–"
        return (f"| {_cmp_name(c)} | {role} | {c['n']} | {nseq} | {c['mean']:+.3f} | {_pct(c['ratio'])} | {ci} | "
                f"{c['p']:.3f} | {holm_p} | {verdict} |")

    lines.append(line(an["primary"], "**primary**"))
    for c in an["secondary"]:
        lines.append(line(c, "secondary"))
    eq = an["equivalence"]
    lines.append(line(eq, "equivalence"))
    lo_m, hi_m = eq["margin_ratio"]
    lines += ["", f"Equivalence (TOST, margin stated in advance): {_cmp_name(eq)} is equivalent when the "
              f"90 % interval of the ratio lies inside [{lo_m:.3f}, {hi_m:.3f}]."]
    if "tost" in eq:
        t = eq["tost"]
        lo, hi = (math.exp(x) if math.isfinite(x) else x for x in t["ci"])
        lines.append(f"Here: ratio {math.exp(t['mean']):.3f}, 90 % interval [{lo:.3f}, {hi:.3f}], "
                     f"TOST p = {t['p']:.3f}: **{'equivalent' if t['equivalent'] else 'not shown equivalent'}**.")
    else:
        lines.append(f"Here: {eq['status']}.")
    return "\n".join(lines) + "\n"


def cost_rows(records) -> list[dict]:
    """One row per run (records are deduplicated: a run is never counted twice)."""
    rows = []
    for rec in records:
        c = rec.costs
        rows.append({
            "strategy": rec.strategy, "seed": rec.seed, "budget_pct": c.get("budget_pct"),
            "sequence_epochs": c.get("sequence_epochs"), "sequence_passes_scored": c.get("sequence_passes_scored"),
            "paper_L_train": c.get("paper_L_train"), "paper_L_remain": c.get("paper_L_remain"),
            "paper_L_full": c.get("paper_L_full"),
            "wall_train_s": c.get("wall_train_s", 0.0), "wall_score_s": c.get("wall_score_s", 0.0),
            "wall_evaluate_s": c.get("wall_evaluate_s", 0.0),
        })
    return sorted(rows, key=lambda r: (_order(r["strategy"]), r["seed"]))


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


def plot(records, t: dict, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    kt, kr = t["columns"][-2], t["columns"][-1]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for s in sorted({r.strategy for r in records}, key=_order):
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
    for r in cost_rows(records):
        if r["budget_pct"] is not None and r["sequence_epochs"] is not None:
            ax.scatter([r["budget_pct"]], [r["sequence_epochs"] + (r["sequence_passes_scored"] or 0)],
                       label=f"{r['strategy']}-s{r['seed']}")
    ax.set_xlabel("budget (% of pool sequences)")
    ax.set_ylabel("sequence-epochs trained + sequences scored (final)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    p = out_dir / "cost_vs_budget.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def compare_records(records, out_dir: str | Path, cc, title: str, baselines=(), source: str = "") -> dict:
    """Table I, the per-sequence tables, the analysis and the costs of deduplicated run records;
    writes table.md, table.json, tidy.csv, tidy.parquet and the PNG plots into ``out_dir``."""
    from activelo_dist.errors import ActiveLOError
    from activelo_dist.pipeline.results import dedupe, tidy_rows, write_tidy
    from activelo_dist.pipeline.stats import analysis, group_table, sequence_table

    records = dedupe([r for r in records if r.kind == "loop"])
    if not records:
        raise ActiveLOError(f"{source or title}: no loop runs to compare (run 'activelo run' first)")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = tidy_rows(records)
    t = group_table(rows)
    t["baselines"] = [{"method": b.strategy,
                       "metrics": {f"{r['group']}/{r['metric']}": r["value"] for r in b.rows if r["sequence"] == ""}}
                      for b in sorted(baselines, key=lambda b: b.strategy)]
    seq = sequence_table(rows, cc.metric)
    an = analysis(rows, cc)
    costs = cost_rows(records)
    md = (render_markdown(t, title) + "\n" + render_analysis(an) + "\n" + render_sequences(seq, cc.metric)
          + "\n" + render_costs(costs))
    from activelo_dist.data.outputs import atomic_write_text, json_safe

    atomic_write_text(out_dir / "table.md", md)
    atomic_write_text(out_dir / "table.json", json.dumps(json_safe(
        {"source": source, "table": {str(k): v for k, v in t["table"].items()}, "std": "sample (ddof 1)",
         "columns": t["columns"], "baselines": t["baselines"], "analysis": an, "costs": costs,
         "runs": [{"strategy": r.strategy, "seed": r.seed, "source": r.source} for r in records]}),
        indent=1, allow_nan=False))
    tidy = write_tidy(rows, out_dir)
    pngs = plot(records, t, out_dir)
    return {"markdown": str(out_dir / "table.md"), "tidy": [str(p) for p in tidy], "plots": [str(p) for p in pngs],
            "n_runs": len(records), "text": md, "table_text": render_markdown(t, title)}


def compare(tracking_uri: str, experiment: str, out_dir: str | Path, cc=None) -> dict:
    """Table I from an MLflow experiment (its mirror of the runs; group-level values only)."""
    from activelo_dist.config import CompareConfig
    from activelo_dist.pipeline.results import records_from_mlflow

    recs = records_from_mlflow(load_runs(tracking_uri, experiment))
    if not recs:
        from activelo_dist.errors import ActiveLOError

        raise ActiveLOError(f"MLflow experiment {experiment!r} has no loop runs (run 'activelo run' first)")
    base = records_from_mlflow(load_runs(tracking_uri, experiment, kind="baseline"))
    return compare_records(recs, out_dir, cc or CompareConfig(), experiment, base, f"MLflow {experiment}")


def compare_runs(runs_dir: str | Path, out_dir: str | Path, cc=None, baselines_dir: str | Path | None = None,
                 title: str = "") -> dict:
    """Table I and the analysis from run folders (``<strategy>-s<seed>/state.json`` + evaluations)."""
    from activelo_dist.config import CompareConfig
    from activelo_dist.pipeline.results import read_baselines, read_run_folders

    runs_dir = Path(runs_dir)
    recs = read_run_folders(runs_dir)
    base = read_baselines(baselines_dir if baselines_dir is not None else runs_dir / "baselines")
    return compare_records(recs, out_dir, cc or CompareConfig(), title or runs_dir.name, base, str(runs_dir))
