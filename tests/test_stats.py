"""core/stats.py against values computed by hand (and, for the power, by simulation)."""

import math

import numpy as np
import pytest
from scipy.stats import t as student_t

from activelo_dist.core.stats import (
    holm,
    mde_paired,
    min_sign_flip_p,
    power_paired,
    sample_std,
    seed_components,
    sign_flip_p,
    t_interval,
    tost,
)


def test_sample_std_is_ddof_one():
    assert sample_std([6.0, 8.0]) == pytest.approx(math.sqrt(2.0))  # population std would be 1.0
    assert math.isnan(sample_std([3.0]))


def test_sign_flip_p_by_enumeration_by_hand():
    # d = (1, 2, 3): |sum| = 6 only for (+,+,+) and (-,-,-): 2 of 8
    assert sign_flip_p([1.0, 2.0, 3.0]) == pytest.approx(2 / 8)
    # d = (1, -1, 2), |sum| = 2; the eight flipped sums: (+,+,+) 2, (+,+,-) -2, (+,-,+) 4, (+,-,-) 0,
    # (-,+,+) 0, (-,+,-) -4, (-,-,+) 2, (-,-,-) -2: six of them have |sum| >= 2
    assert sign_flip_p([1.0, -1.0, 2.0]) == pytest.approx(6 / 8)
    assert min_sign_flip_p(5) == pytest.approx(1 / 16) and min_sign_flip_p(6) == pytest.approx(1 / 32)
    assert sign_flip_p(-np.ones(6)) == pytest.approx(min_sign_flip_p(6))


def test_sign_flip_monte_carlo_beyond_the_exact_limit():
    d = np.r_[np.full(17, -1.0), 0.5, 0.5, 0.5]
    reference = np.mean([abs(sum(s * x for s, x in zip(bits, d, strict=True))) >= abs(d.sum()) - 1e-12
                     for bits in _patterns(len(d), 20000)])
    assert sign_flip_p(d, n_resamples=50_000) == pytest.approx(reference, abs=0.01)


def _patterns(n, k):
    rng = np.random.default_rng(1)
    return rng.choice((1.0, -1.0), size=(k, n))


def test_holm_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 -> x4, x3, x2, x1 = 0.02, 0.03, 0.06, 0.04 -> monotone 0.02, 0.03, 0.06, 0.06
    assert holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def test_t_interval_by_hand():
    mean, lo, hi = t_interval([1.0, 2.0, 3.0])
    half = 4.302652729911275 * 1.0 / math.sqrt(3)  # t(0.975, 2) × sd 1 / sqrt(3)
    assert (mean, lo, hi) == pytest.approx((2.0, 2.0 - half, 2.0 + half))


def test_tost_by_hand():
    d = [0.05, -0.05, 0.0, 0.1, -0.1, 0.0]  # mean 0, sd sqrt(0.025 / 5)
    se = math.sqrt(0.025 / 5) / math.sqrt(6)
    m = math.log(1.2)
    res = tost(d, m)
    assert res["p"] == pytest.approx(student_t.sf(m / se, 5)) and res["equivalent"]
    # the same spread around a mean of 0.15: the upper test fails (0.15 + 90 % half-width > log 1.2)
    far = tost([x + 0.15 for x in d], m)
    assert far["p"] == pytest.approx(student_t.cdf((0.15 - m) / se, 5)) and not far["equivalent"]
    assert far["ci"][1] > m


def test_mde_matches_its_power_and_a_simulation():
    sigma = 0.88
    e9 = mde_paired(sigma, 9)
    assert power_paired(e9, sigma, 9) == pytest.approx(0.8, abs=1e-6)
    # the textbook approximation (t(0.975, 8) + t(0.8, 8)) × sigma / sqrt(9) = (2.306 + 0.889) × 0.88 / 3
    assert e9 == pytest.approx((2.306004 + 0.888890) * sigma / 3, abs=0.005)
    assert mde_paired(sigma, 3) > mde_paired(sigma, 6) > e9 > mde_paired(sigma, 12)
    rng = np.random.default_rng(0)
    d = rng.normal(e9, sigma, size=(20000, 9))
    tstat = d.mean(1) / (d.std(1, ddof=1) / 3.0)
    assert np.mean(np.abs(tstat) > student_t.ppf(0.975, 8)) == pytest.approx(0.8, abs=0.015)


def test_seed_components_by_hand():
    # a = s + e_a, b = s + e_b with a seed term s shared by both arms
    a, b = [1.0, 2.0, 3.0, 4.0], [1.5, 1.5, 3.5, 3.5]
    c = seed_components(a, b)
    var_a, var_b = 5 / 3, 4 / 3  # sum of squares 5 and 4 around the mean 2.5, ddof 1
    var_d = 1 / 3  # d = -0.5, 0.5, -0.5, 0.5: sum of squares 1
    assert math.isclose(c["sd_a"], math.sqrt(var_a)) and math.isclose(c["sd_b"], math.sqrt(var_b))
    assert math.isclose(c["sd_d"], math.sqrt(var_d))
    assert math.isclose(c["shared"], 1 - var_d / (var_a + var_b))  # 8/9
    assert math.isclose(c["r"], 4 / math.sqrt(5 * 4))  # cross products 4
    assert c["n"] == 4
    # two arms that differ by a constant share all their spread; independent arms share none
    assert math.isclose(seed_components(a, [x + 7 for x in a])["shared"], 1.0)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=4000), rng.normal(size=4000)
    assert abs(seed_components(x, y)["shared"]) < 0.05
    assert math.isnan(seed_components([1.0], [2.0])["shared"])
    with pytest.raises(ValueError, match="paired"):
        seed_components([1.0, 2.0], [1.0])
