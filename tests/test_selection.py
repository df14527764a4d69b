"""ITSS selection program (core/itss.py, core/selection.py): intervals, errors, exact reduction vs plain MILP."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from activelo_dist.core.itss import PLAIN_MAX_SEQUENCES, select, select_plain_milp
from activelo_dist.core.selection import (
    equal_count_intervals,
    equal_width_intervals,
    make_intervals,
    merge_candidates,
    min_cover_size,
    select_exact,
    select_knapsack,
    shard_candidates,
    solve_candidates,
)
from activelo_dist.errors import SelectionError


def feasible(sel, a, b, n_so, n_v, u=None):
    sel = np.asarray(sel)
    ok = set(a[sel].tolist()) == set(range(n_so)) and set(b[sel].tolist()) == set(range(n_v))
    ok = ok and len(set(sel.tolist())) == len(sel)
    return ok and (u is None or len(sel) == u)


def brute_force(c, a, b, u, n_so, n_v):
    best = -np.inf
    for S in itertools.combinations(range(len(c)), u):
        S = list(S)
        if feasible(S, a, b, n_so, n_v):
            best = max(best, float(c[S].sum()))
    return best


def random_pool(rng, N, structure):
    """Scores with ties and several degenerate (s_o, v̄) cell structures."""
    n_so, n_v = int(rng.integers(1, 5)), int(rng.integers(1, 5))
    kind = rng.integers(3)
    c = rng.integers(0, 6, N).astype(float) if kind == 0 else (rng.normal(size=N) if kind == 1 else rng.random(N).round(2))
    if structure == "random":
        a, b = rng.integers(0, n_so, N), rng.integers(0, n_v, N)
    elif structure == "diagonal":  # s_o and v̄ perfectly correlated: only diagonal cells
        n_v = n_so
        a = rng.integers(0, n_so, N)
        b = a.copy()
    elif structure == "few_cells":  # a handful of occupied cells, one row of cells much richer
        a, b = rng.integers(0, n_so, N), np.zeros(N, dtype=int)
        k = max(1, N // 20)
        b[:k] = rng.integers(0, n_v, k)
    else:  # "score_aligned": the best sequences all sit in one cell
        a, b = rng.integers(0, n_so, N), rng.integers(0, n_v, N)
        top = np.argsort(-c)[: max(1, N // 3)]
        a[top], b[top] = 0, 0
    # every interval must have a member
    for r in range(n_so):
        if not np.any(a == r):
            a[rng.integers(N)] = r
    for r in range(n_v):
        if not np.any(b == r):
            b[rng.integers(N)] = r
    if len(set(a.tolist())) < n_so or len(set(b.tolist())) < n_v:
        return None
    return c, a, b, n_so, n_v


# ---------------------------------------------------------------------------------------------
# intervals
# ---------------------------------------------------------------------------------------------
def test_equal_count_intervals_split_sorted_values_into_equal_groups():
    rng = np.random.default_rng(0)
    x = rng.normal(size=99)
    iv = equal_count_intervals(x, 3, "s_o")
    assert iv.counts == [33, 33, 33]
    lab = iv.labels(x)
    order = np.argsort(x)
    assert np.all(np.diff(lab[order]) >= 0)  # sorted values, non-decreasing interval
    for g, (lo, hi) in enumerate(iv.ranges):
        assert lo == x[lab == g].min() and hi == x[lab == g].max()
    assert iv.as_dict()["n_intervals"] == 3


def test_ties_stay_in_one_interval_and_empty_intervals_are_an_error():
    x = np.array([0.0, 0, 0, 0, 0, 1, 2, 3])
    iv = equal_count_intervals(x, 2, "s_o")
    lab = iv.labels(x)
    assert len(set(lab[x == 0].tolist())) == 1
    assert iv.counts == [5, 3]  # the cut moved out of the run of ties
    assert equal_count_intervals(np.r_[np.zeros(8), 1, 2], 3, "s_o").counts == [8, 1, 1]
    with pytest.raises(SelectionError, match="n_intervals"):
        equal_count_intervals(np.zeros(10), 2, "v_mean")
    with pytest.raises(SelectionError, match="n_intervals"):
        equal_count_intervals(np.arange(3.0), 4, "s_o")
    with pytest.raises(SelectionError, match="not finite"):
        equal_count_intervals(np.array([0.0, np.nan, 1.0]), 2, "s_o")


def test_equal_width_intervals_and_their_empty_bins():
    x = np.array([0.0, 1, 2, 3, 10])
    iv = equal_width_intervals(x, 2, "v_mean")
    assert iv.edges.tolist() == [5.0] and iv.counts == [4, 1]
    assert make_intervals(x, 2, "v_mean", "equal_count").counts == [3, 2]
    with pytest.raises(SelectionError, match="equal_count"):
        equal_width_intervals(x, 3, "v_mean")  # (3.33, 6.67] is empty
    with pytest.raises(SelectionError, match="interval kind"):
        make_intervals(x, 2, "v_mean", "quantile")


# ---------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------
def test_ill_posed_requests_say_what_to_change():
    c = np.arange(6.0)
    a = np.array([0, 0, 1, 1, 2, 2])
    b = np.array([0, 1, 2, 0, 1, 2])
    with pytest.raises(SelectionError, match="larger than the pool"):
        select_exact(c, a, b, 7)
    with pytest.raises(SelectionError, match="at least 3"):
        select_exact(c, a, b, 2)
    with pytest.raises(SelectionError, match="u must be >= 1"):
        select_exact(c, a, b, 0)
    with pytest.raises(SelectionError, match=r"interval\(s\) \[3\]"):
        select_exact(c, a, b, 4, n_so=4, n_v=3)
    with pytest.raises(SelectionError, match="not finite"):
        select_exact(np.r_[c[:-1], np.nan], a, b, 4)


def test_min_cover_size_is_rows_minus_matching():
    # diagonal cells: n covers n s_o rows and n v rows
    assert min_cover_size(np.arange(4), np.arange(4), 4, 4) == 4
    # one s_o row with all v rows: 3 sequences
    assert min_cover_size(np.zeros(3, int), np.arange(3), 1, 3) == 3
    # a star: s_o 0 with v 0..2 and s_o 1..2 with v 0 only -> cover needs 4 (match 2)
    assert min_cover_size(np.array([0, 0, 0, 1, 2]), np.array([0, 1, 2, 0, 0]), 3, 3) == 4


# ---------------------------------------------------------------------------------------------
# exact selection
# ---------------------------------------------------------------------------------------------
def test_hand_made_pool_swaps_in_the_best_of_a_missing_interval():
    # the top 3 by score all sit in s_o interval 0; interval 1 must get its best member (id 4)
    c = np.array([10.0, 9, 8, 1, 3, 2])
    a = np.array([0, 0, 0, 1, 1, 1])
    b = np.array([0, 1, 0, 1, 0, 1])
    r = select_exact(c, a, b, 3)
    assert r.selected.tolist() == [0, 1, 4]
    assert r.objective == 22.0 and r.status == "optimal"
    assert select_plain_milp(c, a, b, 3).objective == 22.0


@pytest.mark.parametrize("structure", ["random", "diagonal", "few_cells", "score_aligned"])
def test_exact_equals_brute_force_on_tiny_pools(structure):
    rng = np.random.default_rng(hash(structure) % 2**32)
    checked = 0
    for _ in range(40):
        pool = random_pool(rng, int(rng.integers(2, 11)), structure)
        if pool is None:
            continue
        c, a, b, n_so, n_v = pool
        need = min_cover_size(a, b, n_so, n_v)
        for u in range(need, len(c) + 1):
            r = select_exact(c, a, b, u, n_so, n_v)
            assert feasible(r.selected, a, b, n_so, n_v, u)
            assert r.objective == pytest.approx(c[r.selected].sum())
            assert r.objective == pytest.approx(brute_force(c, a, b, u, n_so, n_v), abs=1e-9)
            checked += 1
    assert checked > 50


@pytest.mark.parametrize("seed", range(16))
def test_exact_equals_plain_milp_objective_on_random_pools(seed):
    rng = np.random.default_rng(1000 + seed)
    structure = ["random", "diagonal", "few_cells", "score_aligned"][seed % 4]
    N = int(rng.choice([20, 150, 800, 3000]))
    pool = random_pool(rng, N, structure)
    assert pool is not None
    c, a, b, n_so, n_v = pool
    need = min_cover_size(a, b, n_so, n_v)
    for u in sorted({need, need + 1, n_so + n_v, n_so + n_v + 3, min(N, 25)}):
        if u > N:
            continue
        exact = select_exact(c, a, b, u, n_so, n_v)
        plain = select_plain_milp(c, a, b, u, n_so, n_v, time_limit_s=60)
        assert plain.status == "optimal"
        assert feasible(exact.selected, a, b, n_so, n_v, u)
        assert exact.objective == pytest.approx(plain.objective, abs=1e-7), (N, u, structure)
        assert exact.n_variables <= n_so + n_v + n_so * n_v
        assert exact.n_fixed == max(0, u - n_so - n_v)


@pytest.mark.parametrize("seed", range(6))
def test_plain_program_and_reduction_pick_the_same_sequences_where_scores_are_distinct(seed):
    """With distinct scores Eq. 10 has one optimum (generically): the plain program and the
    reduction return the same sequences, not only the same objective."""
    rng = np.random.default_rng(2000 + seed)
    structure = ["random", "diagonal", "few_cells", "score_aligned"][seed % 4]
    pool = random_pool(rng, int(rng.choice([11, 60, 400])), structure)
    assert pool is not None
    c, a, b, n_so, n_v = pool
    c = c + rng.uniform(0, 1e-3, len(c))  # break the pool's deliberate ties
    need = min_cover_size(a, b, n_so, n_v)
    for u in sorted({need, n_so + n_v, min(len(c), 6)}):
        if u < need or u > len(c):
            continue
        plain = select_plain_milp(c, a, b, u, n_so, n_v, mip_rel_gap=0.0)
        exact = select_exact(c, a, b, u, n_so, n_v)
        assert plain.status == exact.status == "optimal"
        assert plain.selected.tolist() == exact.selected.tolist(), (structure, len(c), u)


def test_select_uses_the_plain_program_for_small_pools_and_the_reduction_beyond():
    rng = np.random.default_rng(5)
    for N, method in ((40, "plain_milp"), (PLAIN_MAX_SEQUENCES, "plain_milp"), (PLAIN_MAX_SEQUENCES + 1, "exact")):
        c, a, b = rng.uniform(0, 10, N), rng.integers(0, 2, N), rng.integers(0, 2, N)
        res = select(c, a, b, 6, 2, 2)
        assert res.method == method and res.status == "optimal"
        assert res.selected.tolist() == select_exact(c, a, b, 6, 2, 2).selected.tolist()
    with pytest.raises(SelectionError, match="larger than the pool"):
        select(np.ones(3), np.array([0, 1, 0]), np.array([0, 0, 1]), 4)


def test_shard_candidates_merge_to_the_single_shard_candidates():
    rng = np.random.default_rng(3)
    N, u = 5000, 9
    c = rng.integers(0, 50, N).astype(float)  # many ties: the index must break them the same way
    a, b = rng.integers(0, 3, N), rng.integers(0, 4, N)
    whole = shard_candidates(c, a, b, k=u)
    cuts = np.sort(rng.choice(np.arange(1, N), 6, replace=False))
    parts = [shard_candidates(c[s:e], a[s:e], b[s:e], k=u, index=np.arange(s, e))
             for s, e in zip(np.r_[0, cuts], np.r_[cuts, N], strict=True)]
    merged = merge_candidates(parts)
    assert merged.index.tolist() == whole.index.tolist()
    assert merged.n_total == N
    # associativity: merging merged halves gives the same
    again = merge_candidates([merge_candidates(parts[:3]), merge_candidates(parts[3:])])
    assert again.index.tolist() == whole.index.tolist()
    r = solve_candidates(merged, u, 3, 4)
    assert r.objective == pytest.approx(select_plain_milp(c, a, b, u).objective)
    assert len(merged) <= u + 12
    with pytest.raises(SelectionError, match="overlap"):
        merge_candidates([parts[0], parts[0]])
    with pytest.raises(SelectionError, match="recompute"):
        solve_candidates(merged, u + 1, 3, 4)


def test_exact_handles_a_large_pool_quickly():
    rng = np.random.default_rng(4)
    N = 200_000
    c = rng.random(N)
    a, b = rng.integers(0, 3, N), rng.integers(0, 3, N)
    r = select_exact(c, a, b, 6, 3, 3)
    assert feasible(r.selected, a, b, 3, 3, 6)
    assert r.solve_time_s < 5.0
    assert r.objective >= np.sort(c)[-6:].sum() - 1e-3  # near the unconstrained top 6 at this size


# ---------------------------------------------------------------------------------------------
# knapsack
# ---------------------------------------------------------------------------------------------
def test_knapsack_matches_brute_force_and_reports_a_gap():
    rng = np.random.default_rng(5)
    for _ in range(8):
        N = 10
        c = rng.integers(1, 20, N).astype(float)
        w = rng.integers(100, 1000, N).astype(float)
        a, b = rng.integers(0, 2, N), rng.integers(0, 2, N)
        if len(set(a)) < 2 or len(set(b)) < 2:
            continue
        B = float(w.sum() * 0.4)
        best = -np.inf
        for m in range(1, 1 << N):
            S = [i for i in range(N) if m >> i & 1]
            if w[S].sum() <= B and feasible(S, a, b, 2, 2):
                best = max(best, c[S].sum())
        if not np.isfinite(best):
            with pytest.raises(SelectionError):
                select_knapsack(c, w, B, a, b, time_limit_s=10)
            continue
        r = select_knapsack(c, w, B, a, b, time_limit_s=10, mip_rel_gap=0)
        assert r.objective == pytest.approx(best)
        assert w[r.selected].sum() <= B + 1e-9 and feasible(r.selected, a, b, 2, 2)
        assert r.status == "optimal" and r.gap is not None and r.gap <= 1e-6
        assert r.bound >= r.objective - 1e-6


def test_knapsack_budget_below_any_cover_is_an_error():
    c = np.ones(4)
    w = np.array([500.0, 600, 700, 800])
    a = np.array([0, 0, 1, 1])
    b = np.array([0, 1, 0, 1])
    with pytest.raises(SelectionError, match="raise the budget"):
        select_knapsack(c, w, 650.0, a, b)
    r = select_knapsack(c, w, 1300.0, a, b)
    assert sorted(r.selected.tolist()) in ([0, 3], [1, 2])
