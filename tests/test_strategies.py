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


def test_activelo_adds_midrank_percentiles():
    s = get_strategy("activelo", AISConfig(srl_weight=1.0, pil_weight=1.0, pil_floor=0.0))
    # finite srl a .1, c .2, b=e .3 -> pct a .125 c .375 b=e .75; pil b=e 1, c 2, d 3, a 4 -> b=e .2 c .5 d .7 a .9
    # a: 1.025, b: .95, c: .875, e: .95, d: NaN
    assert s.rank(IDS, SCORES, np.random.default_rng(0)) == ["a", "b", "e", "c", "d"]
    only_srl = get_strategy("activelo", AISConfig(srl_weight=1.0, pil_weight=0.0))
    assert only_srl.rank(IDS, SCORES, None)[:2] == ["b", "e"]


def test_random_is_seeded_and_ignores_scores():
    s = get_strategy("random")
    a = s.rank(IDS, SCORES, np.random.default_rng(3))
    b = s.rank(IDS, SCORES, np.random.default_rng(3))
    c = [s.rank(IDS, SCORES, np.random.default_rng(k)) for k in range(20)]
    assert a == b and sorted(a) == sorted(IDS)
    assert len({tuple(x) for x in c}) > 5
    assert not s.needs_scores and s.init_from_itss  # random adds to the ITSS initial set (the paper)
    ri = get_strategy("random_init")
    assert not ri.needs_scores and not ri.init_from_itss and ri.init_only


def test_full_selects_all_without_scoring():
    s = get_strategy("full")
    assert s.selects_all and not s.needs_scores


def test_registry_rejects_unknown():
    oracles = {"oracle", "oracle_reducible", "oracle_rotation", "oracle_gain", "oracle_gain_log"}
    assert set(STRATEGIES) == {"activelo", "srl", "pil", "random", "random_init", "full", "snow_first"} | oracles
    # the oracles are the only strategies that read ground truth; they and snow_first (metadata) are
    # the controls, and snow_first is the only one that reads the catalog instead of scores
    assert {n for n, c in STRATEGIES.items() if c.needs_ground_truth} == oracles
    assert {n for n, c in STRATEGIES.items() if c.diagnostic} == oracles | {"snow_first"}
    assert {n for n, c in STRATEGIES.items() if c.catalog_columns} == {"snow_first"}
    assert {n: c.needs_val_gradient for n, c in STRATEGIES.items() if c.needs_val_gradient} == \
        {"oracle_gain": "pooled", "oracle_gain_log": "log_sequence"}
    from activelo_dist.config import StrategyConfig

    assert "oracle" not in StrategyConfig().names
    with pytest.raises(ConfigError, match=r"unknown strategy 'greedy'.*activelo"):
        get_strategy("greedy")


def test_srl_and_pil_are_eq17_weights_and_match_their_columns():
    from activelo_dist.pipeline.strategies import ActiveLO, PILOnly, SRLOnly, eq17

    rng = np.random.default_rng(5)
    ids = [f"s{i}" for i in range(50)]
    table = {"sequence_id": np.array(ids, dtype=object),
             "srl": rng.gamma(2.0, 0.1, 50), "pil": rng.gamma(0.5, 1.0, 50)}
    table["srl"][3] = np.nan
    # Eq. 17 by hand on SCORES, α = 0.7, β = 1.3, PIL floor 1.5: SRL pct (4 finite) a .125, c .375,
    # b = e .75; PIL floored to [4, 1.5, 2, 3, 1.5], pct (5) a .9, b = e .2, c .5, d .7;
    # a .7·.125 + 1.3·.9 = 1.2575, b = e .525 + .26 = .785, c .2625 + .65 = .9125, d NaN (SRL NaN)
    hand = [1.2575, 0.785, 0.9125, np.nan, 0.785]
    np.testing.assert_allclose(eq17(SCORES["srl"], SCORES["pil"], 0.7, 1.3, 1.5), hand, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose(ActiveLO(0.7, 1.3, 1.5).compute_score(SCORES, None), hand, rtol=1e-12, equal_nan=True)
    # a weight of 0 leaves its term out, NaN included: PIL only, d .7·1.3
    np.testing.assert_allclose(eq17(SCORES["srl"], SCORES["pil"], 0.0, 1.3, 1.5), [1.17, 0.26, 0.65, 0.91, 0.26],
                               rtol=1e-12)
    assert isinstance(SRLOnly(), ActiveLO) and (SRLOnly().srl_weight, SRLOnly().pil_weight) == (1.0, 0.0)
    assert (PILOnly().srl_weight, PILOnly().pil_weight) == (0.0, 1.0)
    # (1, 0) orders exactly as the raw SRL column, (0, 1) as PIL (all above the floor here)
    by_col = sorted((i for i in ids if i != "s3"), key=lambda i: -table["srl"][ids.index(i)]) + ["s3"]
    assert SRLOnly().rank(ids, table, None) == by_col
    assert PILOnly(0.0).rank(ids, table, None) == sorted(ids, key=lambda i: -table["pil"][ids.index(i)])
    with pytest.raises(ConfigError):
        ActiveLO(0.0, 0.0)


def test_snow_first_ranks_the_heaviest_snow_first_without_scoring():
    s = get_strategy("snow_first")
    assert not s.needs_scores and s.diagnostic and s.catalog_columns == ("snow_rate",)
    ids = ["a", "b", "c", "d"]
    cols = {"sequence_id": ids, "snow_rate": np.array([0.2, 3.1, 0.0, 3.1])}
    assert s.select(ids, cols, 3, np.random.default_rng(0)) == ["b", "d", "a"]  # tie by id


def test_snow_first_reads_the_catalog_in_the_remaining_order_and_refuses_missing_values(tmp_path):
    """The driver hands snow_first the catalog's snow_rate of the remaining sequences, in their
    order; a remaining sequence without a snow rate is refused, naming the file."""
    import pyarrow as pa

    from activelo_dist.config import load_config
    from activelo_dist.data.catalog import make_catalog, write_catalog
    from activelo_dist.pipeline.steps import RunSteps

    def rows(rates):
        return [{"sequence_id": f"s{i}", "root": str(tmp_path), "domain": "general" if i < 3 else "snowy",
                 "weather": "clear" if r == 0 else "snow", "snow_rate": r, "n_dynamic": 0, "n_frames": 10,
                 "n_scans": 10, "length_m": 10.0, "split": "pool", "group": ""} for i, r in enumerate(rates)]

    cat = tmp_path / "catalog.parquet"
    write_catalog(make_catalog(rows([0.0, 0.0, 0.0, 1.5, 0.3, 2.4])), cat)
    cfg = load_config([], [f"storage.root={tmp_path / 'store'}", "itss.u=3"])
    steps = RunSteps(cfg, cat, "snow_first", 0, tmp_path / "run")
    assert steps._catalog_columns(pa.array(["s5", "s3", "s4"]))["snow_rate"].tolist() == [2.4, 1.5, 0.3]
    write_catalog(make_catalog(rows([0.0, 0.0, 0.0, 1.5, float("nan"), 2.4])), cat)
    steps = RunSteps(cfg, cat, "snow_first", 0, tmp_path / "run2")
    with pytest.raises(ConfigError, match=r"catalog.parquet: strategy 'snow_first': column 'snow_rate' has missing"):
        steps._catalog_columns(pa.array(["s5", "s3", "s4"]))
