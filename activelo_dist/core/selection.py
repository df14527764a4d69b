"""ITSS selection program (paper Sec. "Linear Programming Selection Process", Eq. 10): intervals,
checks, and the exact reduction for large pools (the program as written is ``core/itss.py``).

    maximise   Σ_s (F_Var(s) + F_Impor(s)) x_s                                  (Eq. 10)
    subject to Σ_s x_s = u,   x_s ∈ {0, 1},
               Σ_{s ∈ I} x_s ≥ 1 for every s_o interval I and every v̄ interval I.

Intervals: the pool's values sorted ascending and cut into ``n_intervals`` equal-count groups
(``equal_count_intervals``); a sequence's *cell* is its (s_o interval, v̄ interval) pair.

Cluster scale: the plain MILP (``core/itss.select_plain_milp``) hands one binary per sequence to
the solver. ``select_exact`` solves the same program exactly from a candidate set of at most
``u + #cells`` sequences and gives the solver at most ``k + #cells`` binaries, where
``k = n_so + n_v`` is the number of coverage rows. Order the pool by (score desc, index asc);
``top(j)`` is the first j sequences of that order.

Lemma 1 (fixed prefix). Let t = max(0, u - k). Some optimum contains top(t).
  Proof. Take an optimum X. For every coverage row r pick one w_r ∈ X covering r; W = {w_r},
  |W| ≤ k. Any y ∈ X \\ W can be swapped for any z ∉ X: cardinality stays u and W still covers
  every row, so X - y + z is feasible. Suppose some a ∈ top(t) is not in X. Then
  (X \\ W) \\ top(t) is not empty: otherwise X \\ W ⊆ top(t) \\ {a}, so |X \\ W| ≤ t - 1, but
  |X \\ W| ≥ u - k = t. Take y in it: y ∉ top(t) and a ∈ top(t), so c_a ≥ c_y, and X - y + a is
  feasible with objective ≥ that of X, hence optimal, containing one more element of top(t)
  and still W. Repeat until top(t) ⊆ X. ∎

Lemma 2 (candidates). Some optimum containing top(t) uses, besides top(t), only
  C = (top(u) \\ top(t)) ∪ {best(c) : c a cell with no member in top(t)},
  best(c) = the first sequence of cell c in the order.
  Proof. Let X ⊇ top(t) be optimal, Y = X \\ top(t), |Y| = R = u - t, P' = pool \\ top(t).
  Rows already covered by top(t) need nothing from Y. Choose witnesses W ⊆ Y for the other
  rows. A witness w of cell c covers a row not covered by top(t), so c has no member in
  top(t) (a member would cover both rows of c), hence best(c) ∈ P'. If best(c) ∈ Y make it
  the witness instead of w; else swap w for best(c) (c_best ≥ c_w, same rows, same size).
  Now every witness is some best(c). The other elements of Y are free (swappable as in
  Lemma 1), so by exchange they can be taken as the best |Y \\ W| elements of P' \\ W; these lie
  in the first |Y \\ W| + |W| = R elements of P', i.e. in top(u) \\ top(t). ∎

Both lemmas hold for any tie order, so the optimum objective equals the plain MILP's; the
property test in tests/test_selection.py checks it on random pools with ties and degenerate
cell structures. The candidate set is mergeable: the top u and the per-cell best of a union
are the top u and per-cell best of the shards' candidates (``shard_candidates`` +
``merge_candidates``), so a cluster computes it per block and the driver merges.

Feasibility: every interval needs a member (else the request is ill-posed); u ≤ pool size;
u ≥ the size of a minimum cover of the rows by cells, which for this bipartite structure
(each sequence covers one s_o row and one v̄ row) is ``n_so + n_v - ν`` with ν a maximum
matching between s_o rows and v̄ rows over the occupied cells (König / Gallai).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import maximum_bipartite_matching

from activelo_dist.errors import SelectionError

logger = logging.getLogger(__name__)

SOLVER = "HIGHS"


# ---------------------------------------------------------------------------------------------
# Intervals
# ---------------------------------------------------------------------------------------------
@dataclass
class Intervals:
    """Equal-count intervals of one quantity. ``edges[g-1]`` is the lower edge of interval g."""

    name: str
    edges: np.ndarray  # [n-1] lower edges of intervals 1..n-1 (interval 0 starts at -inf)
    ranges: list[tuple[float, float]]  # observed [min, max] per interval
    counts: list[int]

    @property
    def n(self) -> int:
        return len(self.edges) + 1

    def labels(self, values: np.ndarray) -> np.ndarray:
        """Interval index of each value: the number of lower edges ≤ value (ties stay together)."""
        return np.searchsorted(self.edges, np.asarray(values, dtype=np.float64), side="right").astype(np.int32)

    def as_dict(self) -> dict:
        return {
            "name": self.name,
            "n_intervals": self.n,
            "lower_edges": [float(e) for e in self.edges],
            "ranges": [[float(a), float(b)] for a, b in self.ranges],
            "counts": [int(c) for c in self.counts],
        }


def equal_count_intervals(values: np.ndarray, n_intervals: int, name: str) -> Intervals:
    """Sort the values, cut them into ``n_intervals`` groups of (near) equal count.

    The ideal cuts sit at sorted positions ``floor(g·N/n + 1/2)``, g = 1..n-1 (the lower group
    takes the extra sequence when N is not divisible). Equal values must share
    a group (membership is by value), so a cut that falls inside a run of ties moves to the
    nearest position where the value changes (and stays after the previous cut). When the
    values have too few distinct levels for ``n_intervals`` groups, the request is ill-posed:
    SelectionError names the quantity and the largest workable ``n_intervals``.
    """
    x = np.asarray(values, dtype=np.float64)
    if n_intervals < 1:
        raise SelectionError(f"{name}: n_intervals must be >= 1, got {n_intervals}")
    if len(x) == 0:
        raise SelectionError(f"{name}: the pool is empty; nothing to split into intervals")
    if not np.all(np.isfinite(x)):
        bad = int(np.count_nonzero(~np.isfinite(x)))
        raise SelectionError(f"{name}: {bad} of {len(x)} values are not finite; drop or recompute those sequences")
    xs = np.sort(x)
    N = len(xs)
    changes = np.flatnonzero(xs[1:] != xs[:-1]) + 1  # positions p with xs[p] > xs[p-1]
    if len(changes) < n_intervals - 1:
        raise SelectionError(
            f"{name}: cannot split {N} sequences into {n_intervals} intervals: only {len(changes) + 1} distinct "
            f"{name} values, so some interval would be empty; lower itss.n_intervals to at most {len(changes) + 1}"
        )
    cuts: list[int] = []
    for g in range(1, n_intervals):
        ideal = int(np.floor(g * N / n_intervals + 0.5))  # round half up: N = 11, n = 2 cuts at 6
        # leave enough change positions for the cuts still to come
        avail = changes[(changes > (cuts[-1] if cuts else 0))]
        avail = avail[: len(avail) - (n_intervals - 1 - g)] if n_intervals - 1 - g else avail
        cuts.append(int(avail[np.argmin(np.abs(avail - ideal))]))
    edges = xs[np.asarray(cuts, dtype=np.int64)] if cuts else np.zeros(0)
    iv = Intervals(name=name, edges=edges, ranges=[], counts=[])
    lab = iv.labels(x)
    counts = np.bincount(lab, minlength=n_intervals)
    iv.counts = [int(c) for c in counts]
    iv.ranges = [(float(x[lab == g].min()), float(x[lab == g].max())) for g in range(n_intervals)]
    return iv


def equal_width_intervals(values: np.ndarray, n_intervals: int, name: str) -> Intervals:
    """Alternative reading of the paper: ``n_intervals`` equal-width bins over [min, max].

    A bin without members is an ill-posed request (coverage impossible): SelectionError.
    """
    x = np.asarray(values, dtype=np.float64)
    if n_intervals < 1:
        raise SelectionError(f"{name}: n_intervals must be >= 1, got {n_intervals}")
    if len(x) == 0:
        raise SelectionError(f"{name}: the pool is empty; nothing to split into intervals")
    if not np.all(np.isfinite(x)):
        raise SelectionError(f"{name}: {int(np.count_nonzero(~np.isfinite(x)))} values are not finite")
    lo, hi = float(x.min()), float(x.max())
    edges = lo + (hi - lo) * np.arange(1, n_intervals) / n_intervals
    iv = Intervals(name=name, edges=edges, ranges=[], counts=[])
    counts = np.bincount(iv.labels(x), minlength=n_intervals)
    if np.any(counts == 0):
        raise SelectionError(
            f"{name}: equal-width interval(s) {np.flatnonzero(counts == 0).tolist()} of {n_intervals} over "
            f"[{lo:g}, {hi:g}] have no sequence; lower itss.n_intervals or use itss.interval_kind=equal_count"
        )
    lab = iv.labels(x)
    iv.counts = [int(c) for c in counts]
    iv.ranges = [(float(x[lab == g].min()), float(x[lab == g].max())) for g in range(n_intervals)]
    return iv


def make_intervals(values: np.ndarray, n_intervals: int, name: str, kind: str = "equal_count") -> Intervals:
    if kind == "equal_count":
        return equal_count_intervals(values, n_intervals, name)
    if kind == "equal_width":
        return equal_width_intervals(values, n_intervals, name)
    raise SelectionError(f"unknown interval kind {kind!r}; expected equal_count or equal_width")


# ---------------------------------------------------------------------------------------------
# Results, checks
# ---------------------------------------------------------------------------------------------
@dataclass
class SelectionResult:
    selected: np.ndarray  # sorted indices into the pool
    objective: float  # Σ score over the selection (Eq. 10)
    status: str  # optimal | timeout | feasible (knapsack with a gap) …
    method: str  # exact | plain_milp | knapsack
    n_variables: int  # binaries handed to the solver
    n_fixed: int = 0  # sequences fixed by Lemma 1
    n_candidates: int = 0
    solve_time_s: float = 0.0
    bound: float | None = None  # best upper bound on the objective (knapsack / timeouts)
    gap: float | None = None  # relative gap (bound - objective) / max(|bound|, 1e-9)
    extra: dict = field(default_factory=dict)


def min_cover_size(so_cell: np.ndarray, v_cell: np.ndarray, n_so: int, n_v: int) -> int:
    """Fewest sequences that touch every s_o row and every v̄ row (n_so + n_v - max matching)."""
    key = np.unique(np.asarray(so_cell, dtype=np.int64) * n_v + np.asarray(v_cell, dtype=np.int64))
    graph = sp.csr_matrix((np.ones(len(key)), (key // n_v, key % n_v)), shape=(n_so, n_v))
    match = maximum_bipartite_matching(graph, perm_type="column")
    return int(n_so + n_v - np.count_nonzero(match >= 0))


def _check_intervals(so_cell, v_cell, n_so: int, n_v: int) -> None:
    """Every interval must have a member (else coverage is impossible: an ill-posed request)."""
    for name, cell, n in (("s_o", so_cell, n_so), ("v_mean", v_cell, n_v)):
        if len(cell) and (cell.min() < 0 or cell.max() >= n):
            raise SelectionError(f"{name} interval labels must be in [0, {n}), found [{cell.min()}, {cell.max()}]")
        present = np.zeros(n, dtype=bool)
        present[cell] = True
        if not present.all():
            raise SelectionError(
                f"{name} interval(s) {np.flatnonzero(~present).tolist()} of {n} have no sequence; "
                f"lower itss.n_intervals or enlarge the pool"
            )


def _check_request(scores, so_cell, v_cell, u: int, n_so: int, n_v: int, n_pool: int) -> None:
    if n_pool == 0:
        raise SelectionError("the pool is empty: no sequence to select (check itss.domain and the catalog's split column)")
    if u < 1:
        raise SelectionError(f"u must be >= 1, got {u}")
    if u > n_pool:
        raise SelectionError(f"u = {u} is larger than the pool ({n_pool} sequences); lower u to at most {n_pool}")
    if not np.all(np.isfinite(scores)):
        raise SelectionError(f"{int(np.count_nonzero(~np.isfinite(scores)))} scores are not finite; recompute the features")
    _check_intervals(so_cell, v_cell, n_so, n_v)
    need = min_cover_size(so_cell, v_cell, n_so, n_v)
    if u < need:
        raise SelectionError(
            f"u = {u} is too small: covering all {n_so} s_o intervals and {n_v} v_mean intervals needs at least "
            f"{need} sequences; raise u to >= {need} or lower itss.n_intervals"
        )


def _n_intervals(cell: np.ndarray, n: int | None) -> int:
    if n is not None:
        return int(n)
    return int(cell.max()) + 1 if len(cell) else 1


def _as_arrays(scores, so_cell, v_cell):
    c = np.asarray(scores, dtype=np.float64).ravel()
    a = np.asarray(so_cell, dtype=np.int64).ravel()
    b = np.asarray(v_cell, dtype=np.int64).ravel()
    if not (len(c) == len(a) == len(b)):
        raise SelectionError(f"scores ({len(c)}), s_o cells ({len(a)}) and v_mean cells ({len(b)}) differ in length")
    return c, a, b


def _coverage_matrix(a: np.ndarray, b: np.ndarray, n_so: int, n_v: int) -> sp.csr_matrix:
    """[n_so + n_v, N] 0/1: row r has a one for every sequence in interval r."""
    N = len(a)
    rows = np.r_[a, n_so + b]
    cols = np.r_[np.arange(N), np.arange(N)]
    return sp.csr_matrix((np.ones(2 * N), (rows, cols)), shape=(n_so + n_v, N))


def _solve_binary(c, constraints_fn, n: int, time_limit_s: float | None, mip_rel_gap: float | None = None):
    """Maximise c·x over x ∈ {0,1}^n with constraints from ``constraints_fn(x)``; HiGHS via cvxpy."""
    x = cp.Variable(n, boolean=True)
    prob = cp.Problem(cp.Maximize(c @ x), constraints_fn(x))
    opts = {}
    if time_limit_s is not None:
        opts["time_limit"] = float(time_limit_s)
    if mip_rel_gap is not None:
        opts["mip_rel_gap"] = float(mip_rel_gap)
    t0 = time.perf_counter()
    try:
        prob.solve(solver=SOLVER, **opts)
    except cp.error.SolverError as exc:
        raise SelectionError(f"HiGHS failed on a {n}-variable selection MILP: {exc}") from exc
    elapsed = time.perf_counter() - t0
    info = prob.solver_stats.extra_stats if prob.solver_stats is not None else None
    return prob, x, elapsed, info


def _highs_bound_gap(info, objective: float) -> tuple[float | None, float | None]:
    """Upper bound on the (maximised) objective and the relative gap from HiGHS' info.

    cvxpy hands HiGHS ``minimise -c·x``; HiGHS' ``mip_dual_bound`` is a lower bound on -c·x.
    """
    if info is None:
        return None, None
    try:
        dual = float(info.mip_dual_bound)
    except (AttributeError, TypeError, ValueError):
        return None, None
    if not np.isfinite(dual):
        return None, None
    bound = -dual
    gap = max(0.0, (bound - objective) / max(abs(bound), 1e-9))
    return bound, gap


# ---------------------------------------------------------------------------------------------
# Exact reduction: candidates per shard, merge, tiny MILP
# ---------------------------------------------------------------------------------------------
@dataclass
class Candidates:
    """Sequences that can matter for a selection of size ≤ k (Lemma 2), in (score desc, index asc) order.

    ``n_total`` counts the sequences the candidates were drawn from.
    """

    index: np.ndarray  # [C] int64 global row index (tie-break key, also the answer)
    score: np.ndarray  # [C] float64
    so_cell: np.ndarray  # [C] int32
    v_cell: np.ndarray  # [C] int32
    k: int
    n_total: int

    def __len__(self) -> int:
        return len(self.index)


def _order(score: np.ndarray, index: np.ndarray) -> np.ndarray:
    return np.lexsort((index, -score))  # score desc, then index asc


def _reduce(index, score, a, b, k: int, n_total: int) -> Candidates:
    order = _order(score, index)
    top = order[:k]
    # best of each (s_o, v) cell: first occurrence in the order
    cell = a[order] * (int(b.max()) + 1 if len(b) else 1) + b[order]
    _, first = np.unique(cell, return_index=True)
    keep = np.union1d(top, order[first])
    keep = keep[_order(score[keep], index[keep])]
    return Candidates(index[keep].astype(np.int64), score[keep].astype(np.float64),
                      a[keep].astype(np.int32), b[keep].astype(np.int32), int(k), int(n_total))


def shard_candidates(scores, so_cell, v_cell, k: int, index=None) -> Candidates:
    """Candidates of one shard: its top ``k`` (= u) sequences and the best of each cell.

    ``index`` is the global row index of each sequence (default 0..n-1); it breaks ties, so it
    must be the same key on every shard.
    """
    c, a, b = _as_arrays(scores, so_cell, v_cell)
    idx = np.arange(len(c), dtype=np.int64) if index is None else np.asarray(index, dtype=np.int64).ravel()
    if len(idx) != len(c):
        raise SelectionError(f"index ({len(idx)}) and scores ({len(c)}) differ in length")
    if k < 1:
        raise SelectionError(f"k must be >= 1, got {k}")
    if len(c) == 0:
        return Candidates(idx[:0], c[:0], a[:0].astype(np.int32), b[:0].astype(np.int32), int(k), 0)
    return _reduce(idx, c, a, b, int(k), len(c))


def merge_candidates(parts: list[Candidates]) -> Candidates:
    """Candidates of the union of shards (associative: merge in any grouping)."""
    parts = [p for p in parts if p is not None]
    if not parts:
        raise SelectionError("no candidate sets to merge (the pool is empty)")
    k = parts[0].k
    if any(p.k != k for p in parts):
        raise SelectionError(f"candidate sets were computed for different k: {sorted({p.k for p in parts})}")
    n_total = int(sum(p.n_total for p in parts))
    idx = np.concatenate([p.index for p in parts])
    if len(np.unique(idx)) != len(idx):
        raise SelectionError("candidate sets overlap (the same global index appears in two shards); shard the pool disjointly")
    if len(idx) == 0:
        return parts[0]
    return _reduce(idx, np.concatenate([p.score for p in parts]), np.concatenate([p.so_cell for p in parts]).astype(np.int64),
                   np.concatenate([p.v_cell for p in parts]).astype(np.int64), k, n_total)


def solve_candidates(cands: Candidates, u: int, n_so: int, n_v: int, time_limit_s: float | None = None) -> SelectionResult:
    """Exact selection from merged candidates (Lemma 1 fixes the prefix, a tiny MILP does the rest)."""
    if u > cands.k:
        raise SelectionError(f"candidates were computed for u <= {cands.k}, asked for u = {u}; recompute them with k >= u")
    a = cands.so_cell.astype(np.int64)
    b = cands.v_cell.astype(np.int64)
    c = cands.score
    _check_request(c, a, b, u, n_so, n_v, cands.n_total)
    k_rows = n_so + n_v
    t = max(0, u - k_rows)
    R = u - t
    fixed = np.arange(t)  # candidates are in order, so top(t) = first t rows (Lemma 1)
    covered_so = np.zeros(n_so, dtype=bool)
    covered_v = np.zeros(n_v, dtype=bool)
    covered_so[a[fixed]] = True
    covered_v[b[fixed]] = True
    cell_has_fixed = np.zeros((n_so, n_v), dtype=bool)
    cell_has_fixed[a[fixed], b[fixed]] = True
    # Lemma 2: next R in the order, plus the best of every cell with no fixed member.
    rest = np.arange(t, len(c))
    cell_key = a[rest] * n_v + b[rest]
    _, first = np.unique(cell_key, return_index=True)
    best_rest = rest[first]
    best_rest = best_rest[~cell_has_fixed[a[best_rest], b[best_rest]]]
    var = np.union1d(np.arange(t, min(t + R, len(c))), best_rest)  # candidate rows for the MILP
    t0 = time.perf_counter()
    if covered_so.all() and covered_v.all():
        chosen = np.arange(t, t + R)  # nothing left to cover: the next R in the order
        n_var = 0
        status = "optimal"
    else:
        cv, av, bv = c[var], a[var], b[var]
        rows = [np.flatnonzero(~covered_so), np.flatnonzero(~covered_v)]

        def cons(x):
            out = [cp.sum(x) == R]
            for r in rows[0]:
                out.append(cp.sum(x[np.flatnonzero(av == r)]) >= 1)
            for r in rows[1]:
                out.append(cp.sum(x[np.flatnonzero(bv == r)]) >= 1)
            return out

        prob, x, _, _ = _solve_binary(cv, cons, len(var), time_limit_s)
        if x.value is None:
            raise SelectionError(f"the reduced selection MILP ({len(var)} binaries) returned {prob.status}")
        chosen = var[np.flatnonzero(x.value > 0.5)]
        n_var = len(var)
        status = "optimal" if prob.status == cp.OPTIMAL else str(prob.status)
    rows_sel = np.r_[fixed, chosen]
    sel = np.sort(cands.index[rows_sel])
    obj = float(c[rows_sel].sum())
    return SelectionResult(sel, obj, status, "exact", n_var, n_fixed=t, n_candidates=len(cands),
                           solve_time_s=time.perf_counter() - t0)


def select_exact(scores, so_cell, v_cell, u: int, n_so: int | None = None, n_v: int | None = None,
                 time_limit_s: float | None = None) -> SelectionResult:
    """Eq. 10, exactly, via the reduction (one shard). Same optimum objective as ``itss.select_plain_milp``."""
    t0 = time.perf_counter()
    c, a, b = _as_arrays(scores, so_cell, v_cell)
    n_so, n_v = _n_intervals(a, n_so), _n_intervals(b, n_v)
    if len(c) == 0 or u < 1 or u > len(c) or not np.all(np.isfinite(c)):
        _check_request(c, a, b, u, n_so, n_v, len(c))  # raises the right message
    for name, cell, n in (("s_o", a, n_so), ("v_mean", b, n_v)):
        if cell.min() < 0 or cell.max() >= n:
            raise SelectionError(f"{name} interval labels must be in [0, {n}), found [{cell.min()}, {cell.max()}]")
    # The candidates keep every occupied cell, so the full checks run on them (solve_candidates).
    cands = shard_candidates(c, a, b, k=u)
    res = solve_candidates(cands, u, n_so, n_v, time_limit_s)
    res.solve_time_s = time.perf_counter() - t0
    return res


# ---------------------------------------------------------------------------------------------
# Budget in frames or metres: knapsack with coverage
# ---------------------------------------------------------------------------------------------
def select_knapsack(scores, costs, budget: float, so_cell, v_cell, n_so: int | None = None, n_v: int | None = None,
                    time_limit_s: float = 30.0, mip_rel_gap: float = 1e-4) -> SelectionResult:
    """maximise Σ c_s x_s  s.t.  Σ cost_s x_s ≤ budget, every interval covered, x binary.

    Sequences differ in length, so a budget in frames or metres is a knapsack. Solved by HiGHS
    with a time limit; the result reports HiGHS' dual bound and the relative gap (0 when proven
    optimal). Sequences that cannot fit alone (cost > budget) are dropped before the solve.
    """
    c, a, b = _as_arrays(scores, so_cell, v_cell)
    w = np.asarray(costs, dtype=np.float64).ravel()
    if len(w) != len(c):
        raise SelectionError(f"costs ({len(w)}) and scores ({len(c)}) differ in length")
    if not budget > 0:
        raise SelectionError(f"the budget must be > 0, got {budget}")
    if np.any(w < 0) or not np.all(np.isfinite(w)):
        raise SelectionError("costs must be finite and >= 0")
    n_so, n_v = _n_intervals(a, n_so), _n_intervals(b, n_v)
    if len(c) == 0:
        raise SelectionError("the pool is empty: no sequence to select")
    if not np.all(np.isfinite(c)):
        raise SelectionError(f"{int(np.count_nonzero(~np.isfinite(c)))} scores are not finite; recompute the features")
    _check_intervals(a, b, n_so, n_v)
    fits = np.flatnonzero(w <= budget)
    # Lower bound on the cheapest cover: every row needs its cheapest member.
    need = 0.0
    for r in range(n_so):
        m = w[a == r]
        need = max(need, float(m.min()))
    for r in range(n_v):
        m = w[b == r]
        need = max(need, float(m.min()))
    for name, lab, n in (("s_o", a, n_so), ("v_mean", b, n_v)):
        missing = sorted(set(range(n)) - set(lab[fits].tolist()))
        if missing:
            raise SelectionError(
                f"budget {budget:g} is smaller than the cheapest sequence of {name} interval(s) {missing}; "
                f"raise the budget (at least {need:g}) or lower itss.n_intervals"
            )
    cf, af, bf, wf = c[fits], a[fits], b[fits], w[fits]
    M = _coverage_matrix(af, bf, n_so, n_v)
    prob, x, elapsed, info = _solve_binary(cf, lambda x: [wf @ x <= budget, M @ x >= 1], len(fits), time_limit_s, mip_rel_gap)
    valid = x.value is not None
    if valid:
        pick = np.flatnonzero(x.value > 0.5)
        valid = bool(wf[pick].sum() <= budget * (1 + 1e-9) and np.all(M[:, pick].sum(axis=1) >= 1))
    if not valid:
        if prob.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise SelectionError(
                f"no selection within budget {budget:g} covers every interval; raise the budget or lower itss.n_intervals"
            )
        raise SelectionError(f"the knapsack MILP stopped without a feasible selection ({prob.status}) "
                             f"after {elapsed:.1f} s; raise itss.time_limit_s")
    sel = fits[pick]
    obj = float(c[sel].sum())
    bound, gap = _highs_bound_gap(info, obj)
    status = "optimal" if gap is not None and gap <= mip_rel_gap + 1e-9 else "feasible"
    return SelectionResult(np.sort(sel), obj, status, "knapsack", len(fits), solve_time_s=elapsed, bound=bound, gap=gap,
                           extra={"budget": float(budget), "cost": float(w[sel].sum())})
