"""Statistics of the benchmark's comparisons: paired over seeds, small n, stated in advance.

Every comparison of two arms is a vector ``d`` of per-seed paired differences (the same seed is
the same training order and augmentations in both arms). On it:

- ``sample_std``: the spread of a column of Table I (ddof 1, the unbiased sample variance);
- ``t_interval``: mean and 95 % Student-t interval over seeds;
- ``sign_flip_p``: the exact two-sided sign-flip (paired permutation) p-value of the mean: under
  the null the sign of each seed's difference is exchangeable, so the 2^n sign patterns are
  equally likely. With n seeds the smallest attainable p is 2 / 2^n: n >= 6 is needed to reach
  p < 0.05 at all (``min_sign_flip_p``);
- ``holm``: Holm's step-down adjustment of a family of p-values;
- ``tost``: two one-sided t tests for equivalence within ``±margin``;
- ``mde_paired``: the minimum detectable effect of a two-sided paired t test at a power;
- ``seed_components``: how much of two arms' spread over seeds they share (the seed's training
  order and start) and how much is theirs (what each arm selected).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

EXACT_MAX_N = 16  # up to 2^16 sign patterns enumerated; beyond, a seeded Monte Carlo estimate


def sample_std(x) -> float:
    """Sample standard deviation (ddof 1); NaN below two values."""
    a = np.asarray(x, dtype=float)
    return float(a.std(ddof=1)) if a.size > 1 else math.nan


def t_interval(d, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, lower, upper): the Student-t interval of the mean of ``d`` (±inf below two values)."""
    from scipy.stats import t as student_t

    a = np.asarray(d, dtype=float)
    mean = float(a.mean()) if a.size else math.nan
    if a.size < 2:
        return mean, -math.inf, math.inf
    half = float(student_t.ppf(0.5 + level / 2, a.size - 1)) * float(a.std(ddof=1)) / math.sqrt(a.size)
    return mean, mean - half, mean + half


def min_sign_flip_p(n: int) -> float:
    """The smallest two-sided sign-flip p-value that n paired values can give (2 / 2^n, at most 1)."""
    return min(1.0, 2.0 / 2.0 ** n) if n > 0 else 1.0


def sign_flip_p(d, n_resamples: int = 200_000, seed: int = 0) -> float:
    """Two-sided sign-flip p-value of mean(d) = 0: P(|mean of sign-flipped d| >= |mean(d)|).

    Exact (every one of the 2^n sign patterns, the observed one included) for n <= 16; beyond,
    ``n_resamples`` random patterns with the observed one counted, (k + 1) / (N + 1)."""
    a = np.asarray(d, dtype=float)
    n = a.size
    if n == 0:
        return 1.0
    obs = abs(a.sum())
    tol = 1e-12 * max(1.0, float(np.abs(a).sum()))  # ties of equal |sum| count as extreme
    if n <= EXACT_MAX_N:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=n)))  # [2^n, n]
        sums = np.abs(signs @ a)
        return float(np.mean(sums >= obs - tol))
    rng = np.random.default_rng(seed)
    signs = rng.choice((1.0, -1.0), size=(n_resamples, n))
    k = int(np.sum(np.abs(signs @ a) >= obs - tol))
    return (k + 1) / (n_resamples + 1)


def holm(pvals) -> list[float]:
    """Holm's step-down adjusted p-values (same order as given): p_(i) × (m − i + 1), made
    monotone and capped at 1. A hypothesis is rejected at α where its adjusted p < α."""
    p = np.asarray(pvals, dtype=float)
    m = p.size
    order = np.argsort(p, kind="stable")
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


def tost(d, margin: float, alpha: float = 0.05) -> dict:
    """Equivalence of mean(d) to 0 within ``(−margin, +margin)``: two one-sided paired t tests.

    p = max(p_lower, p_upper); equivalent when p < α, which is the (1 − 2α) t interval lying
    inside the margins. Below two values nothing can be shown (p = 1)."""
    from scipy.stats import t as student_t

    a = np.asarray(d, dtype=float)
    n = a.size
    if margin <= 0:
        raise ValueError(f"equivalence margin must be > 0, got {margin}")
    mean, lo, hi = t_interval(a, 1.0 - 2.0 * alpha)
    if n < 2 or float(a.std(ddof=1)) == 0.0:
        inside = n >= 2 and -margin < mean < margin
        p = 0.0 if inside else 1.0
        return {"mean": mean, "ci": [lo, hi], "ci_level": 1 - 2 * alpha, "margin": margin, "p_lower": p,
                "p_upper": p, "p": p, "equivalent": bool(p < alpha), "n": n}
    se = float(a.std(ddof=1)) / math.sqrt(n)
    p_lower = float(student_t.sf((mean + margin) / se, n - 1))  # H0: mean <= −margin
    p_upper = float(student_t.cdf((mean - margin) / se, n - 1))  # H0: mean >= +margin
    p = max(p_lower, p_upper)
    return {"mean": mean, "ci": [lo, hi], "ci_level": 1 - 2 * alpha, "margin": margin, "p_lower": p_lower,
            "p_upper": p_upper, "p": p, "equivalent": bool(p < alpha), "n": n}


def power_paired(effect: float, sigma: float, n: int, alpha: float = 0.05) -> float:
    """Power of the two-sided one-sample (paired) t test at a true mean difference ``effect``."""
    from scipy.stats import nct
    from scipy.stats import t as student_t

    if n < 2:
        return math.nan
    df = n - 1
    crit = float(student_t.ppf(1 - alpha / 2, df))
    ncp = effect / (sigma / math.sqrt(n))
    return float(nct.sf(crit, df, ncp) + nct.cdf(-crit, df, ncp))


def mde_paired(sigma: float, n: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """Smallest true mean difference the two-sided paired t test at ``alpha`` detects with
    ``power``, for per-seed differences of standard deviation ``sigma`` (noncentral t, exact)."""
    from scipy.optimize import brentq

    if n < 2:
        return math.inf
    hi = sigma
    while power_paired(hi, sigma, n, alpha) < power:
        hi *= 2.0
    return float(brentq(lambda e: power_paired(e, sigma, n, alpha) - power, 0.0, hi, xtol=1e-10))


def seed_components(a, b) -> dict:
    """Split two paired arms' spread over seeds into the part they share and the part they do not.

    ``a`` and ``b`` are per-seed values of two arms on the same seeds (e.g. each seed's mean log
    t_rel). With ``a = s + e_a`` and ``b = s + e_b`` (``s`` the seed's shared training order and
    start, ``e`` what differs between the arms, e.g. what each selected), ``var(a - b) = var(e_a) +
    var(e_b)``, so ``shared = 1 - var(a - b) / (var(a) + var(b))`` is the share of the variance the
    seed explains. Returns ``sd_a``, ``sd_b``, ``sd_d`` (sample, ddof 1), ``r`` (Pearson of a and b),
    ``shared`` and ``n``; NaN below two seeds or without spread."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"seed_components: paired per-seed vectors of one shape, got {x.shape} and {y.shape}")
    n = int(x.size)
    if n < 2:
        return {"sd_a": math.nan, "sd_b": math.nan, "sd_d": math.nan, "r": math.nan, "shared": math.nan, "n": n}
    va, vb, vd = float(x.var(ddof=1)), float(y.var(ddof=1)), float((x - y).var(ddof=1))
    r = float(np.corrcoef(x, y)[0, 1]) if va > 0 and vb > 0 else math.nan
    shared = 1.0 - vd / (va + vb) if va + vb > 0 else math.nan
    return {"sd_a": math.sqrt(va), "sd_b": math.sqrt(vb), "sd_d": math.sqrt(vd), "r": r, "shared": shared, "n": n}
