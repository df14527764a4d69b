"""Strategies: exact rankings on hand-made score tables (baal-style)."""

import numpy as np
import pytest

from activelo_dist.config import AISConfig
from activelo_dist.errors import ConfigError
from activelo_dist.pipeline.strategies import STRATEGIES, get_strategy

IDS = ["a", "b", "c", "d", "e"]
SCORES = {
    "sequence_id": np.array(IDS, dtype=object),
    "srl": np.array([0.10, 0.30, 0.20, np.nan, 0.30]),
    "pil": np.array([4.0, 1.0, 2.0, 3.0, 1.0]),
}


@pytest.mark.parametrize(
    "name, expected",
    [
        ("srl", ["b", "e", "c", "a", "d"]),  # tie b/e broken by id, NaN last
        ("pil", ["a", "d", "c", "b", "e"]),
    ],
)
def test_exact_rankings(name, expected):
    s = get_strategy(name)
    assert s.rank(IDS, SCORES, np.random.default_rng(0)) == expected
    assert s.select(IDS, SCORES, 2, np.random.default_rng(0)) == expected[:2]


def test_activelo_combines_normalised_terms():
    s = get_strategy("activelo", AISConfig(srl_weight=1.0, pil_weight=1.0, normalise=True))
    # medians: srl 0.25 (finite values), pil 2.0 -> a: 0.4+2=2.4, b: 1.2+.5=1.7, c: .8+1=1.8, e: 1.7, d: NaN
    assert s.rank(IDS, SCORES, np.random.default_rng(0)) == ["a", "c", "b", "e", "d"]
    only_srl = get_strategy("activelo", AISConfig(srl_weight=1.0, pil_weight=0.0))
    assert only_srl.rank(IDS, SCORES, None)[:2] == ["b", "e"]


def test_random_is_seeded_and_ignores_scores():
    s = get_strategy("random")
    a = s.rank(IDS, SCORES, np.random.default_rng(3))
    b = s.rank(IDS, SCORES, np.random.default_rng(3))
    c = [s.rank(IDS, SCORES, np.random.default_rng(k)) for k in range(20)]
    assert a == b and sorted(a) == sorted(IDS)
    assert len({tuple(x) for x in c}) > 5
    assert not s.needs_scores and not s.init_from_itss


def test_full_selects_all_without_scoring():
    s = get_strategy("full")
    assert s.selects_all and not s.needs_scores


def test_registry_rejects_unknown():
    assert set(STRATEGIES) == {"activelo", "srl", "pil", "random", "full"}
    with pytest.raises(ConfigError, match=r"unknown strategy 'greedy'.*activelo"):
        get_strategy("greedy")


def test_activelo_is_the_combination_of_srl_and_pil_and_matches_eq17():
    from activelo_dist.core.ais import sequence_score
    from activelo_dist.pipeline.strategies import ActiveLO, Combine, PILOnly, SRLOnly

    rng = np.random.default_rng(5)
    table = {"sequence_id": np.array([f"s{i}" for i in range(50)], dtype=object),
             "srl": rng.gamma(2.0, 0.1, 50), "pil": rng.gamma(0.5, 1.0, 50)}
    table["srl"][3] = np.nan
    for normalise, normalise_pil in ((True, None), (True, False), (False, None)):
        a = ActiveLO(0.7, 1.3, normalise, normalise_pil)
        assert [type(p) for p in a.parts] == [SRLOnly, PILOnly]
        want = sequence_score(table["srl"], table["pil"], 0.7, 1.3, normalise, normalise_pil)
        np.testing.assert_allclose(a.compute_score(table, None), want, equal_nan=True)
    # any strategies combine; scoring needs follow the parts
    c = Combine([SRLOnly(), get_strategy("random")], [1.0, 0.0])
    assert c.needs_scores
    assert c.select(list(table["sequence_id"]), table, 3, np.random.default_rng(0)) == \
        SRLOnly().select(list(table["sequence_id"]), table, 3, None)
    with pytest.raises(ValueError, match="one weight"):
        Combine([SRLOnly()], [1.0, 2.0])
