"""The paper's protocol: budgets evaluated, the lr drop, random's draw, and Eq. 17 with both terms at work.

Fast tier: configs/benchmark.yaml as shipped, real catalogs on disk, hand-made score tables. The
whole loop under this protocol is in tests/test_protocol_e2e.py (slow).
"""

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from activelo_dist.config import load_config
from activelo_dist.errors import ConfigError
from activelo_dist.pipeline import protocol
from activelo_dist.pipeline.strategies import eq17, get_strategy, term_diagnostics, top_h

BENCHMARK = Path(__file__).resolve().parents[1] / "configs" / "benchmark.yaml"
N_POOL = 69  # the benchmark pool (configs/benchmark.yaml header)


def test_every_configured_budget_of_the_benchmark_is_evaluated():
    cfg = load_config([BENCHMARK])
    assert cfg.ais.h == 5  # the paper's h
    assert sorted(cfg.strategy.eval_budgets_pct) == [9, 23, 38, 52]
    protocol.check_protocol(cfg, N_POOL)
    rounds = protocol.eval_rounds(cfg, N_POOL, cfg.strategy.rounds)
    pct = {r: 100.0 * protocol.planned_selected(cfg, N_POOL, r) / N_POOL for r in rounds}
    for b in cfg.strategy.eval_budgets_pct:  # each budget has an evaluated round within one point
        assert min(abs(p - b) for p in pct.values()) < 1.0, (b, pct)
    # the AIS ablation arms run the same rounds, so they are evaluated at 23/38/52 % as well
    for name in ("srl", "pil"):
        assert name in cfg.strategy.names and not get_strategy(name).init_only
    assert "random_init" in cfg.strategy.names and get_strategy("random_init").init_only
    # and no other round is evaluated
    assert len(rounds) == 4


def test_an_unreachable_budget_fails_before_any_work():
    cfg = load_config([BENCHMARK], ["strategy.eval_budgets_pct=[9, 75]"])
    with pytest.raises(ConfigError, match=r"eval_budgets_pct: 75 % is not reached"):
        protocol.check_protocol(cfg, N_POOL)


def test_the_full_run_reaches_the_lr_drop():
    from activelo_dist.pipeline.train import lr_for_epoch

    cfg = load_config([BENCHMARK])
    drop = protocol.lr_drop_epoch(cfg)
    assert drop == cfg.strategy.epochs_init
    full = [lr_for_epoch(e, cfg.train.lr, cfg.train.lr_after, drop) for e in range(cfg.strategy.epochs_full)]
    assert full[0] == cfg.train.lr and full[-1] == cfg.train.lr_after
    # an active run trains its rounds after the drop
    assert lr_for_epoch(cfg.strategy.epochs_init, cfg.train.lr, cfg.train.lr_after, drop) == cfg.train.lr_after
    with pytest.raises(ConfigError, match="epochs_full"):
        load_config([BENCHMARK], [f"strategy.epochs_full={cfg.strategy.epochs_init}"])


def test_settling_each_round_ends_every_training_call_at_the_low_lr():
    """strategy.lr_settle_epochs = k: every call (round 0, each round, the full pool) trains at
    train.lr and then its last k epochs at train.lr_after, wherever it starts."""
    from activelo_dist.pipeline.train import lr_for_epoch

    cfg = load_config([BENCHMARK], ["strategy.lr_settle_epochs=1"])
    sc, tr = cfg.strategy, cfg.train
    calls = [(0, sc.epochs_init)] + [(sc.epochs_init + r * sc.epochs_round, sc.epochs_round) for r in range(sc.rounds)]
    for start, epochs in [*calls, (0, sc.epochs_full)]:
        drop = protocol.lr_drop_epoch(cfg, start, epochs)
        lrs = [lr_for_epoch(e, tr.lr, tr.lr_after, drop) for e in range(start, start + epochs)]
        assert lrs == [tr.lr] * (epochs - 1) + [tr.lr_after], (start, epochs)
    with pytest.raises(ValueError, match="pass them"):
        protocol.lr_drop_epoch(cfg)
    with pytest.raises(ConfigError, match="lr_settle_epochs"):
        load_config([BENCHMARK], [f"strategy.lr_settle_epochs={sc.epochs_round}"])


def _catalog(tmp_path: Path):
    from activelo_dist.data.catalog import Catalog

    n_gen, n_snow = 11, 58
    ids = [f"kitti{i:02d}" for i in range(n_gen)] + [f"snow{i:03d}" for i in range(n_snow)]
    n = len(ids)
    table = pa.table({"sequence_id": ids, "root": [str(tmp_path)] * n,
                      "domain": ["general"] * n_gen + ["snowy"] * n_snow,
                      "weather": ["clear"] * n_gen + ["snow"] * n_snow, "snow_rate": [0.0] * n_gen + [1.0] * n_snow,
                      "n_dynamic": [0] * n, "n_frames": [36] * n, "n_scans": [36] * n, "length_m": [100.0] * n,
                      "split": ["pool"] * n, "group": [""] * n})
    return Catalog(table)


def test_random_initial_picks_are_all_of_the_itss_domain(tmp_path):
    cat = _catalog(tmp_path)
    draws = [protocol.draw_from_domain(cat, "general", 6, np.random.default_rng(s)) for s in range(20)]
    assert all(len(d) == 6 and all(x.startswith("kitti") for x in d) for d in draws)
    assert len({tuple(d) for d in draws}) > 5  # seeded, not fixed
    with pytest.raises(ConfigError, match="only 11 sequences of domain 'general'"):
        protocol.draw_from_domain(cat, "general", 12, np.random.default_rng(0))


def bulk_plus_tail(n: int = 63, seed: int = 0) -> dict:
    """A round's score table shaped as measured on the benchmark pool (docs/active_loop.md): SRL a
    skewed positive spread, PIL a bulk of numerically consistent sequences below the floor and a
    heavy tail, PIL only loosely related to SRL."""
    rng = np.random.default_rng(seed)
    srl = 0.04 * np.exp(0.3 * rng.normal(size=n))
    pil = 10 ** rng.uniform(-7, -4, n)  # bulk: below the 1e-3 floor (noise)
    tail = rng.choice(n, size=n // 5, replace=False)
    pil[tail] = 10 ** rng.uniform(-3, -1.5, len(tail))  # up to 0.03: too small to move SRL / median
    return {"sequence_id": np.array([f"s{i:02d}" for i in range(n)], dtype=object), "srl": srl, "pil": pil}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_activelo_top_h_differs_from_both_single_terms_on_a_bulk_plus_tail_table(seed):
    t = bulk_plus_tail(seed=seed)
    ids = list(t["sequence_id"])
    h = 5
    a = set(get_strategy("activelo").select(ids, t, h, None))
    s = set(get_strategy("srl").select(ids, t, h, None))
    p = set(get_strategy("pil").select(ids, t, h, None))
    assert a != s and a != p
    # the combined column of the scores table is the very same Eq. 17
    assert top_h(ids, eq17(t["srl"], t["pil"]), h) == a
    d = term_diagnostics(t, h)
    assert d["ais_top_h_not_in_srl"] == len(a - s) > 0 and d["ais_top_h_not_in_pil"] == len(a - p) > 0
    assert -1 <= d["ais_kendall_tau_srl_pil"] <= 1 and d["ais_pil_below_floor"] > 0.5


def test_pil_below_the_floor_ties_instead_of_ranking_by_noise():
    t = bulk_plus_tail()
    ids = list(t["sequence_id"])
    below = t["pil"] < 1e-3
    pil = get_strategy("pil").compute_score(t, None)
    assert len(set(pil[below])) == 1  # one mid-rank for the whole bulk
    order = get_strategy("pil").rank(ids, t, None)
    bulk = [i for i in order if below[ids.index(i)]]
    assert bulk == sorted(bulk)  # the bulk in id order, not by float noise
    assert order[: int((~below).sum())] == sorted((i for i in ids if not below[ids.index(i)]),
                                                   key=lambda i: -t["pil"][ids.index(i)])
