"""ITSS selection (paper Eq. 10): the program as written, and the exact reduction beside it.

    maximise   Σ_s (F_Var(s) + F_Impor(s)) x_s                                  (Eq. 10)
    subject to Σ_s x_s = u,   x_s ∈ {0, 1},
               Σ_{s ∈ I} x_s ≥ 1 for every s_o interval I and every v̄ interval I.

``select_plain_milp`` hands that program to HiGHS as it stands, one binary per sequence.
``select`` is what ITSS calls: the plain program for a pool of up to ``PLAIN_MAX_SEQUENCES``,
else ``selection.select_exact``, the reduction that solves the same program exactly from at most
``u + #cells`` candidates (Lemmas 1-2 in ``core/selection.py``; ~0.8 s at 10⁶ sequences where
the plain program does not finish in 300 s, docs/itss.md). tests/test_selection.py checks that
the two give the same optimum on random pools with ties and degenerate cell structures, and the
same sequences where the scores are distinct.
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np

from activelo_dist.core.selection import (
    SOLVER,
    SelectionResult,
    _as_arrays,
    _check_request,
    _coverage_matrix,
    _highs_bound_gap,
    _n_intervals,
    select_exact,
)
from activelo_dist.errors import SelectionError

# Up to this many sequences the plain program is solved as is (the paper's pool has 69; 0.09 s at
# 10³ on random scores, 2 cores); beyond, the reduction: the plain program's time grows to ~1 s at
# 10⁴ and ~70 s at 10⁵, and pools with many tied scores already take HiGHS tens of seconds at 800.
PLAIN_MAX_SEQUENCES = 200


def select_plain_milp(scores, so_cell, v_cell, u: int, n_so: int | None = None, n_v: int | None = None,
                      time_limit_s: float | None = None, mip_rel_gap: float | None = None) -> SelectionResult:
    """Eq. 10 handed to HiGHS as is: ``scores[s]`` = F_Var(s) + F_Impor(s); ``so_cell[s]``, ``v_cell[s]``
    the sequence's s_o and v̄ intervals. Status ``optimal`` when HiGHS proved optimality (within
    ``mip_rel_gap``, HiGHS' own default when None), ``timeout`` when the time limit stopped it
    (the incumbent, if any, is returned with HiGHS' bound and gap)."""
    c, a, b = _as_arrays(scores, so_cell, v_cell)
    n_so, n_v = _n_intervals(a, n_so), _n_intervals(b, n_v)
    _check_request(c, a, b, u, n_so, n_v, len(c))
    M = _coverage_matrix(a, b, n_so, n_v)  # [n_so + n_v, N]: row I has a one for each sequence in interval I
    x = cp.Variable(len(c), boolean=True)  # x_s: sequence s selected
    constraints = [cp.sum(x) == u, M @ x >= 1]  # u sequences; every s_o and every v̄ interval has one
    problem = cp.Problem(cp.Maximize(c @ x), constraints)  # Eq. 10
    opts = {k: float(v) for k, v in (("time_limit", time_limit_s), ("mip_rel_gap", mip_rel_gap)) if v is not None}
    t0 = time.perf_counter()
    try:
        problem.solve(solver=SOLVER, **opts)
    except cp.error.SolverError as exc:
        raise SelectionError(f"HiGHS failed on a {len(c)}-variable selection MILP: {exc}") from exc
    elapsed = time.perf_counter() - t0
    status = {cp.OPTIMAL: "optimal", cp.USER_LIMIT: "timeout"}.get(problem.status, str(problem.status))
    sel, obj = np.zeros(0, dtype=np.int64), float("nan")
    if x.value is not None:
        chosen = np.flatnonzero(x.value > 0.5)
        if len(chosen) == u and np.all(M[:, chosen].sum(axis=1) >= 1):  # a real incumbent, not garbage
            sel, obj = chosen, float(c[chosen].sum())
    info = problem.solver_stats.extra_stats if problem.solver_stats is not None else None
    bound, gap = _highs_bound_gap(info, obj) if np.isfinite(obj) else (None, None)
    return SelectionResult(sel, obj, status, "plain_milp", len(c), solve_time_s=elapsed, bound=bound, gap=gap)


def select(scores, so_cell, v_cell, u: int, n_so: int | None = None, n_v: int | None = None,
           time_limit_s: float | None = None, plain_max: int = PLAIN_MAX_SEQUENCES) -> SelectionResult:
    """Eq. 10, exactly: the plain program for up to ``plain_max`` sequences (solved to a proven
    optimum, no relative gap), the reduction beyond. Same optimum either way."""
    if len(np.ravel(scores)) <= plain_max:
        res = select_plain_milp(scores, so_cell, v_cell, u, n_so, n_v, time_limit_s, mip_rel_gap=0.0)
        if res.status == "optimal":
            return res
        # a timed-out plain program: the reduction has the same optimum and no such limit in practice
    return select_exact(scores, so_cell, v_cell, u, n_so, n_v, time_limit_s)
