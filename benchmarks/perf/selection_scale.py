"""ITSS selection time vs pool size: exact reduction vs the plain MILP (one binary per sequence).

    python benchmarks/perf/selection_scale.py [--sizes 1000 10000 100000 1000000] [--u 6] [--n-intervals 2]
                                         [--plain-limit 120] [--plain-max 100000] [--ray]

A synthetic features table (the five Eq. 8-9 terms, s_o, v̄; distributions shaped like the
real KITTI features) is written to parquet per size. Timed from the table in memory (numpy
columns) to the selection: robust normalisation, F_Var + F_Impor, equal-count intervals, the
exact reduction + tiny MILP (HiGHS via cvxpy). ``parquet_read_s`` is reading the seven needed
columns back. The plain MILP runs with a time limit (status "timeout" when it hits it) for
sizes up to ``--plain-max``, in a child process killed after ``--plain-wall`` seconds in all
(cvxpy's compile is outside HiGHS' limit), also recorded as "timeout". ``--ray`` also times the Ray Data candidate path (per-block candidates,
merged on the driver) for each size.

Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402
import pyarrow.parquet as pq  # noqa: E402

from activelo_dist.core.itss import select_plain_milp  # noqa: E402
from activelo_dist.core.selection import equal_count_intervals, select_exact  # noqa: E402
from activelo_dist.core.trajectory import diversity_scores, pool_term_stats, raw_terms  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

COLS = ["row_index", "s_o", "v_mean", "theta_std", "l_std", "v_std", "turn_speed_sum", "length_m"]


def synthetic_features(n: int, seed: int) -> pa.Table:
    rng = np.random.default_rng(seed)
    straight = rng.random(n) < 0.15  # sequences without inner nodes: σθ = 0, Σ|Δv|θ = 0
    return pa.table({
        "row_index": np.arange(n, dtype=np.int64),
        "s_o": np.clip(rng.normal(0.1, 0.04, n), 0, 1).round(4),  # 4 decimals: ties, as in real tables
        "v_mean": rng.gamma(6.0, 1.5, n),
        "theta_std": np.where(straight, 0.0, rng.gamma(2.0, 0.2, n)),
        "l_std": rng.gamma(2.0, 60.0, n),
        "v_std": rng.gamma(2.0, 0.8, n),
        "turn_speed_sum": np.where(straight, 0.0, rng.gamma(1.5, 15.0, n)),
        "length_m": rng.gamma(3.0, 600.0, n),
    })


def select_from_columns(cols: dict, u: int, n_intervals: int, lambdas, normalisation: str, plain_limit=None):
    terms = raw_terms(cols["theta_std"], cols["l_std"], cols["v_std"], cols["turn_speed_sum"], cols["length_m"])
    stats = pool_term_stats(terms, normalisation)
    F_var, F_impor = diversity_scores(terms, lambdas, stats)  # Eq. 8-9
    score = F_var + F_impor
    so_iv = equal_count_intervals(cols["s_o"], n_intervals, "s_o")
    v_iv = equal_count_intervals(cols["v_mean"], n_intervals, "v_mean")
    a, b = so_iv.labels(cols["s_o"]), v_iv.labels(cols["v_mean"])
    if plain_limit is None:
        return select_exact(score, a, b, u, so_iv.n, v_iv.n)
    return select_plain_milp(score, a, b, u, so_iv.n, v_iv.n, time_limit_s=plain_limit)


def _num(x):
    return float(x) if x is not None and np.isfinite(x) else None


def _plain_worker(path: str, u: int, n_intervals: int, lambdas, norm: str, limit: float, q) -> None:
    t = pq.read_table(path, columns=COLS)
    cols = {c: t.column(c).to_numpy() for c in COLS}
    t0 = time.perf_counter()
    r = select_from_columns(cols, u, n_intervals, lambdas, norm, plain_limit=limit)
    q.put({"plain_s": time.perf_counter() - t0, "plain_status": r.status, "plain_objective": r.objective, "plain_gap": r.gap})


def run_plain(path, u, n_intervals, lambdas, norm, limit: float, wall: float) -> dict:
    """Plain MILP in a child process: HiGHS gets ``limit``; cvxpy's compile is not covered by it, so
    the child is killed after ``wall`` seconds in all and recorded as a timeout."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # not fork: the parent may hold Ray threads
    q = ctx.Queue()
    p = ctx.Process(target=_plain_worker, args=(str(path), u, n_intervals, lambdas, norm, limit, q))
    t0 = time.perf_counter()
    p.start()
    p.join(wall)
    if p.is_alive():
        p.kill()
        p.join()
        return {"plain_s": time.perf_counter() - t0, "plain_status": "timeout", "plain_objective": None,
                "plain_gap": None, "plain_note": f"killed after {wall:.0f} s wall (cvxpy compile + HiGHS)"}
    return q.get()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="*", type=int, default=[1000, 10_000, 100_000, 1_000_000])
    ap.add_argument("--u", type=int, default=6)
    ap.add_argument("--n-intervals", type=int, default=2)
    ap.add_argument("--plain-limit", type=float, default=120.0)
    ap.add_argument("--plain-max", type=int, default=1_000_000)
    ap.add_argument("--plain-wall", type=float, default=300.0, help="kill the plain MILP after this many s in all")
    ap.add_argument("--ray", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    lambdas, norm = (1.0, 1.0, 1.0, 1.0, 1.0), "robust"
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="selection_scale_"))
    print(f"{'pool':>9} {'exact_s':>8} {'parquet_read_s':>14} {'exact_vars':>10} {'plain_s':>8} {'plain_status':>12} "
          f"{'objective':>12} {'plain_objective':>15} {'ray_s':>7}")
    for n in args.sizes:
        table = synthetic_features(n, args.seed + n)
        path = tmp / f"features_{n}.parquet"
        pq.write_table(table, path)
        t0 = time.perf_counter()
        cols_t = pq.read_table(path, columns=COLS)
        read_s = time.perf_counter() - t0
        cols = {c: cols_t.column(c).to_numpy() for c in COLS}
        t0 = time.perf_counter()
        ex = select_from_columns(cols, args.u, args.n_intervals, lambdas, norm)
        exact_s = time.perf_counter() - t0
        row = {"pool": n, "exact_s": exact_s, "parquet_read_s": read_s, "exact_variables": ex.n_variables,
               "exact_candidates": ex.n_candidates, "objective": ex.objective, "selected": ex.selected.tolist()}
        if n <= args.plain_max:
            row.update(run_plain(path, args.u, args.n_intervals, lambdas, norm, args.plain_limit, args.plain_wall))
            if row["plain_status"] == "optimal":
                row["same_objective"] = bool(abs(row["plain_objective"] - ex.objective) <= 1e-7 * max(1.0, abs(ex.objective)))
        else:
            row.update(plain_s=None, plain_status="skipped", plain_objective=None)
        if args.ray:
            import ray

            from activelo_dist.config import RayConfig
            from activelo_dist.pipeline.itss import select_distributed
            from activelo_dist.pipeline.ray_utils import init_ray

            init_ray(RayConfig(num_cpus=2))
            ds = ray.data.read_parquet(str(path)).materialize()
            t0 = time.perf_counter()
            rres, _, _ = select_distributed(ds, args.u, args.n_intervals, lambdas, norm)
            row["ray_s"] = time.perf_counter() - t0
            row["ray_same_selection"] = rres.selected.tolist() == ex.selected.tolist()
        rows.append(row)
        ps = f"{row['plain_s']:.2f}" if row.get("plain_s") is not None else "-"
        po = f"{row['plain_objective']:.6f}" if row.get("plain_objective") is not None and np.isfinite(row["plain_objective"]) else "-"
        rs = f"{row['ray_s']:.2f}" if "ray_s" in row else "-"
        print(f"{n:>9} {exact_s:>8.3f} {read_s:>14.3f} {ex.n_variables:>10} {ps:>8} {row['plain_status']:>12} "
              f"{ex.objective:>12.6f} {po:>15} {rs:>7}", flush=True)
    summary = {
        "benchmark": "selection_scale",
        "u": args.u,
        "n_intervals": args.n_intervals,
        "plain_time_limit_s": args.plain_limit,
        "exact_seconds_by_pool": {str(r["pool"]): round(r["exact_s"], 4) for r in rows},
        "parquet_read_seconds_by_pool": {str(r["pool"]): round(r["parquet_read_s"], 4) for r in rows},
        "plain_seconds_by_pool": {str(r["pool"]): (round(r["plain_s"], 3) if r.get("plain_s") is not None else None) for r in rows},
        "plain_status_by_pool": {str(r["pool"]): r["plain_status"] for r in rows},
        "plain_objective_by_pool": {str(r["pool"]): _num(r.get("plain_objective")) for r in rows},
        "exact_objective_by_pool": {str(r["pool"]): r["objective"] for r in rows},
        "same_objective_where_both_optimal": all(r.get("same_objective", True) for r in rows),
        "exact_1e6_seconds": next((round(r["exact_s"], 4) for r in rows if r["pool"] == 1_000_000), None),
        "ray_seconds_by_pool": {str(r["pool"]): round(r["ray_s"], 3) for r in rows if "ray_s" in r} or None,
    }
    harness.report(summary)


if __name__ == "__main__":
    main()
