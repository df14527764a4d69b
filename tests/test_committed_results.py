"""The benchmark's committed run folders stay readable, and the analysis they give is the one their
table.json (and so docs/results.md) reports: the current pieces (docs/results/runs/, read with
docs/results/table.json) and those of the training loss before (docs/results/loss-before-2026-12-18/)."""

import json
import math
from pathlib import Path

import pytest
import yaml

from activelo_dist.config import load_config
from activelo_dist.pipeline.results import read_run_folders, tidy_rows
from activelo_dist.pipeline.stats import analysis

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"


@pytest.mark.parametrize("runs, table", [
    (RESULTS / "runs", RESULTS / "table.json"),
    (RESULTS / "loss-before-2026-12-18" / "runs", RESULTS / "loss-before-2026-12-18" / "table.json"),
], ids=["current", "loss-before"])
def test_committed_runs_are_read_and_give_the_committed_primary_endpoint(runs, table):
    recs = read_run_folders(runs)
    keys = {r.key() for r in recs}
    assert {("activelo", 0), ("random", 0), ("oracle", 0), ("activelo", 1), ("random", 1), ("oracle", 1)} <= keys
    for r in recs:  # every loop run of the protocol is evaluated at the configured budgets
        if r.strategy in ("activelo", "random", "oracle"):
            assert {row["budget"] for row in r.rows} == {9, 23, 38, 52}, r.run
            assert {row["sequence"] for row in r.rows if row["sequence"]} and \
                len({row["sequence"] for row in r.rows if row["sequence"]}) == 18, r.run
    cfg = load_config(REPO / "configs" / "benchmark.yaml")
    an = analysis(tidy_rows(recs), cfg.compare)
    committed = json.loads(table.read_text())["analysis"]
    assert an["primary"]["seeds"] == committed["primary"]["seeds"]
    assert all(math.isclose(x, y, rel_tol=1e-12) for x, y in zip(an["primary"]["d"], committed["primary"]["d"], strict=True))
    assert an["primary"]["decided"] is False  # n < 6: the plan cannot decide, and says so


def _committed_oracle_comparison(base: Path) -> dict:
    """A random + oracle piece (seed 0, every budget) read from ``base/runs``: its oracle − random
    comparison, checked equal to what ``base/table.json`` reports."""
    recs = read_run_folders(base / "runs")
    assert {r.key() for r in recs} == {("random", 0), ("oracle", 0)}
    for r in recs:
        assert {row["budget"] for row in r.rows} == {9, 23, 38, 52}, r.run
    cfg = load_config(REPO / "configs" / "benchmark.yaml")
    an = analysis(tidy_rows(recs), cfg.compare)
    committed = json.loads((base / "table.json").read_text())["analysis"]

    def oracle(a):
        return next(c for c in a["secondary"] if c["a"] == "oracle" and c["b"] == "random")

    mine, theirs = oracle(an), oracle(committed)
    assert mine["seeds"] == theirs["seeds"] == [0]
    assert math.isclose(mine["d"][0], theirs["d"][0], rel_tol=1e-12)
    assert mine["decided"] is False
    return mine


def test_the_restart_on_the_source_weights_is_read_and_gives_its_committed_oracle_comparison():
    """The first piece on the loss with the source weights (docs/results/source-weights/)."""
    mine = _committed_oracle_comparison(RESULTS / "source-weights")
    assert mine["d"][0] > 0  # the oracle trails random on this seed (docs/results.md "Piece 5")


def test_the_piece_on_the_redescending_loss_is_read_and_gives_its_committed_oracle_comparison():
    """Piece 6, on the redescending loss (docs/results/redescend/, ``train.redescend_scale_m=0.1``)."""
    base = RESULTS / "redescend"
    mine = _committed_oracle_comparison(base)
    assert mine["d"][0] > 0  # the oracle still trails random on this seed (docs/results.md "Piece 6")
    configs = list((base / "runs").rglob("config.yaml"))
    assert len(configs) == 2
    for run in configs:  # the piece ran on the redescending cost
        assert yaml.safe_load(run.read_text())["train"]["redescend_scale_m"] == 0.1, run


def test_the_three_oracle_pieces_are_read_and_give_their_committed_comparisons():
    """Pieces 7 and 8 (docs/results/oracles/): random, the oracle and its two other forms (the
    reducible error, the rotation error), read with the pieces' compare overlay."""
    recs, by = _read("oracles")
    assert set(by) == {("random", 0), ("random", 1), ("oracle", 0), ("oracle_reducible", 0),
                       ("oracle_reducible", 1), ("oracle_rotation", 0)}
    for r in recs:
        assert {row["budget"] for row in r.rows} == {9, 23, 38, 52}, r.run
    for name, seeds in (("oracle", [0]), ("oracle_reducible", [0, 1]), ("oracle_rotation", [0])):
        mine = _committed_comparison(recs, "oracles", name, budgets=(23, 38, 52))
        assert mine["seeds"] == seeds
        assert all(d > 0 for d in mine["d"]), name  # every form trails random on every seed (docs/results.md "Piece 7")
        assert mine["decided"] is False


def _read(*folders: str):
    """The run records under ``docs/results/<folder>/runs`` of each folder, and the same keyed by
    (strategy, seed)."""
    recs = [r for f in folders for r in read_run_folders(RESULTS / f / "runs")]
    by = {r.key(): r for r in recs}
    assert len(by) == len(recs), "a (strategy, seed) is committed twice"
    return recs, by


def _rows(rec, budget: int) -> list:
    return sorted((row["sequence"], row["group"], row["metric"], row["value"]) for row in rec.rows
                  if row["budget"] == budget and row["sequence"])


def _committed_comparison(recs, folder: str, a: str, b: str = "random", budgets=(26, 43, 59)) -> dict:
    """``a`` − ``b`` as the analysis gives it from ``recs`` (read with the benchmark config and
    ``docs/results/<folder>/compare.yaml``), checked equal to what ``<folder>/table.json`` reports:
    the same budgets, seeds and per-seed d."""
    base = RESULTS / folder
    cfg = load_config([REPO / "configs" / "benchmark.yaml", base / "compare.yaml"])
    an = analysis(tidy_rows(recs), cfg.compare)
    committed = json.loads((base / "table.json").read_text())["analysis"]

    def pick(x):
        return next(c for c in [x["primary"], *x["secondary"]]
                    if c["a"] == a and c["b"] == b and c["budgets"] == list(budgets))

    mine, theirs = pick(an), pick(committed)
    assert mine["seeds"] == theirs["seeds"]
    assert all(math.isclose(x, y, rel_tol=1e-12) for x, y in zip(mine["d"], theirs["d"], strict=True))
    assert mine["decided"] == theirs["decided"]
    return mine


def _reuses_random_round_0(by, arm: str, seeds) -> None:
    """Each seed of ``arm`` is evaluated at the four budgets, and its 10 % rows are random's of the
    same seed, row for row (its round 0 was random's, reused or retrained deterministically)."""
    for k in seeds:
        assert {row["budget"] for row in by[arm, k].rows} == {10, 26, 43, 59}, (arm, k)
        assert _rows(by[arm, k], 10) == _rows(by["random", k], 10) and _rows(by[arm, k], 10), (arm, k)


def _arm_piece(arm: str, seeds: list, folder: str, *beside: str):
    """One arm's piece (``docs/results/<folder>``) read beside the pieces it is paired with: exactly
    ``seeds`` of ``arm``, each on random's round 0, and its ``arm`` − random over 26-59 % as committed."""
    recs, by = _read(folder, *beside)
    assert sorted(k for s, k in by if s == arm) == seeds
    _reuses_random_round_0(by, arm, seeds)
    mine = _committed_comparison(recs, folder, arm)
    assert mine["seeds"] == seeds
    return recs, by, mine


def test_the_pieces_on_the_pool_without_open_scenes_are_read_and_give_their_committed_comparison():
    """Pieces 9 and 10 (docs/results/no-open/): random and the oracle on the pool without its 8 open
    sequences, seeds 0-7, evaluated at the same rounds (9.8 / 26.2 / 42.6 / 59.0 % of its 61
    sequences), read with the pieces' compare overlay."""
    seeds = list(range(8))
    recs, by = _read("no-open")
    assert set(by) == {(s, k) for s in ("random", "oracle") for k in seeds}
    _reuses_random_round_0(by, "oracle", seeds)
    mine = _committed_comparison(recs, "no-open", "oracle")
    assert mine["seeds"] == seeds
    # docs/results.md "Pieces 9 and 10": a tie, bounded: the 95 % interval holds 0 and excludes an
    # oracle win of more than 1 % (it reaches -0.4 %; on the whole pool the oracle trailed by +17 %)
    lo, hi = mine["ci95"]
    assert mine["decided"] is False and lo < 0 < hi
    assert lo > -0.01 and hi < 0.03


def test_the_val_gradient_oracle_pieces_are_read_with_their_pairs_and_give_their_committed_comparison():
    """Pieces 11 and 12 (docs/results/oracle-gain/): the val-gradient oracle, seeds 0, 1, 2 and 5,
    read beside pieces 9 and 10's random and oracle (seeds 0-7); each seed's 9 % model is theirs (the
    same evaluation, row for row: retrained for seeds 0-2, reused for seed 5)."""
    gain_seeds = [0, 1, 2, 5]
    recs, by = _read("oracle-gain", "no-open")
    assert set(by) == {("oracle_gain", k) for k in gain_seeds} | {(s, k) for s in ("random", "oracle") for k in range(8)}
    _reuses_random_round_0(by, "oracle_gain", gain_seeds)
    mine = _committed_comparison(recs, "oracle-gain", "oracle_gain")
    assert mine["seeds"] == gain_seeds
    # docs/results.md "Pieces 11 and 12": it trails random on every seed (+1.2 to +2.3 %), its
    # interval excludes 0, and n = 4 < 6 decides nothing by the pre-stated sign-flip test
    assert all(d > 0 for d in mine["d"]) and mine["decided"] is False
    lo, hi = mine["ci95"]
    assert 0 < lo and hi < 0.03


def _gm_t_rel(rec, budget: int) -> dict[str, float]:
    return {row["sequence"]: row["value"] for row in rec.rows
            if row["budget"] == budget and row["sequence"] and row["metric"] == "t_rel"}


def test_the_schedule_piece_is_read_and_gives_what_docs_results_reports():
    """Piece 13 (docs/results.md "Piece 13"): no lr drop, random and the oracle at seed 0, beside
    piece 9's seed 0 with the drop; the val six-round table and the one-round runs it rests on."""
    import numpy as np
    import pandas as pd

    base = RESULTS / "schedule"
    nodrop = {r.strategy: r for r in read_run_folders(base / "runs")}
    drop = {r.strategy: r for r in read_run_folders(RESULTS / "no-open" / "runs" / "2026-12-24-piece9")}
    assert set(nodrop) == set(drop) == {"random", "oracle"}
    for r in nodrop.values():  # no round of piece 13 dropped the lr; piece 9's rounds after 0 did
        st = json.loads((base / "runs" / "2026-12-24-piece13" / r.run / "state.json").read_text())
        assert {lr for rec in st["rounds"] for lr in rec["lr"]} == {1e-3}
    gm = {}
    for label, recs in (("drop", drop), ("nodrop", nodrop)):
        for arm, rec in recs.items():
            for b in (10, 26, 43, 59):
                v = _gm_t_rel(rec, b)
                assert len(v) == 18, (label, arm, b)
                gm[label, arm, b] = v
    assert gm["drop", "random", 10] == gm["nodrop", "random", 10] == gm["nodrop", "oracle", 10]

    def geo(v):
        return float(np.exp(np.mean(np.log(list(v.values())))))

    assert round(geo(gm["drop", "random", 59]), 3) == 0.486 and round(geo(gm["nodrop", "random", 59]), 3) == 0.551
    assert round(geo(gm["nodrop", "random", 26]), 3) == 0.518 < round(geo(gm["drop", "random", 26]), 3) == 0.698
    d = [np.mean([np.log(gm["nodrop", "oracle", b][s] / gm["nodrop", "random", b][s]) for s in gm["nodrop", "random", b]])
         for b in (26, 43, 59)]
    assert [round(x, 3) for x in d] == [0.003, -0.034, 0.063]

    val = pd.read_csv(base / "val-six-rounds" / "val_t_rel.csv")
    e = val.groupby(["budget", "schedule"]).t_rel.apply(lambda x: float(np.mean(np.log(x)))).unstack()
    assert e.loc[59].idxmin() == "drop" and e.loc[26, "nodrop"] < e.loc[26, "drop"]
    assert round(e.loc[59, "drop"], 3) == -0.694 and round(e.loc[59, "nodrop"], 3) == -0.455
    assert (val.groupby(["budget", "schedule"]).size() == 6).all()

    one = {}
    for f in (base / "one-round").glob("*-s[0-9].json"):
        j = json.loads(f.read_text())
        one[j["schedule"], j["set"], j["seed"]] = float(np.mean([np.log(r["t_rel"]) for r in j["rows"]]))
    sets = ("light", "heavy", "random1", "random2")
    assert len(one) == 1 + 4 * 5 + 4
    # under the benchmark's schedule the heaviest-snow set beats each of six random sets, the lightest none
    randoms = [one["finetune", f"random{k}", 0] for k in range(1, 7)]
    assert one["finetune", "heavy", 0] < min(randoms) and one["finetune", "light", 0] > max(randoms)
    # one round after round 0, the drop costs 20-24 % on every added set
    assert all(0.20 < 1 - math.exp(one["keep_lr", s, 0] - one["finetune", s, 0]) < 0.25 for s in sets)
    assert round(max(one["finetune", s, 0] for s in sets) - min(one["finetune", s, 0] for s in sets), 3) == 0.073


def test_the_snow_first_pieces_are_read_with_their_pairs_and_give_their_committed_comparison():
    """Piece 14 (docs/results/snow-first/): the snow-first control, read beside pieces 9 and 10's
    random and oracle; each seed's 10 % model is random's (reused: the same evaluation, row for row)."""
    recs, by, mine = _arm_piece("snow_first", list(range(8)), "snow-first", "no-open")
    # docs/results.md "Piece 14": ahead of random on 7 of 8 seeds over 26-59 %, the 95 % interval
    # excludes 0, but the Holm-adjusted sign-flip p (a family of 4) is above 0.05: not decided
    lo, hi = mine["ci95"]
    assert sum(d < 0 for d in mine["d"]) == 7 and hi < 0 and mine["p_holm"] > 0.05 and mine["decided"] is False
    # at 26 % it is ahead on all 8 seeds, which the pre-stated test decides (p 2/256, Holm x4)
    at26 = _committed_comparison(recs, "snow-first", "snow_first", budgets=(26,))
    assert all(d < 0 for d in at26["d"]) and at26["decided"] is True
    assert math.isclose(at26["p"], 2 / 256) and at26["ci95"][1] < 0


def test_the_activelo_pieces_are_read_with_their_pairs_and_give_their_committed_primary_endpoint():
    """Piece 15 (docs/results/activelo/): ActiveLO on the pool without its open sequences, read beside
    random, the oracle (pieces 9 and 10) and snow_first (piece 14) of the same seeds; each seed's 10 %
    model is random's (reused), and every round past 0 records how far Eq. 17's top-h is from each
    single term's."""
    recs, by, mine = _arm_piece("activelo", list(range(9)), "activelo", "snow-first", "no-open")
    # docs/results.md "Piece 15": ahead on 7 of 9 seeds, the interval just reaches past 0, p = 19/256:
    # not decided
    lo, hi = mine["ci95"]
    assert sum(d < 0 for d in mine["d"]) == 7 and lo < 0 < hi < 0.002
    assert math.isclose(mine["p"], 19 / 256) and mine["decided"] is False
    assert round(100 * (mine["ratio"] - 1), 1) == -1.0
    # behind the snow-first control, on 6 of its 8 seeds
    vs_snow = _committed_comparison(recs, "activelo", "activelo", b="snow_first")
    assert vs_snow["seeds"] == list(range(8)) and sum(d > 0 for d in vs_snow["d"]) == 6 and vs_snow["decided"] is False
    for piece in sorted((RESULTS / "activelo" / "runs").iterdir()):
        for st_path in piece.glob("activelo-s*/state.json"):
            st = json.loads(st_path.read_text())
            terms = [r["ais_terms"] for r in st["rounds"] if r.get("ais_terms")]
            assert len(terms) == 6, st_path  # rounds 0-5 score and select
            assert all(0 <= t["ais_top_h_not_in_srl"] <= 5 and 0 <= t["ais_top_h_not_in_pil"] <= 5 for t in terms)
            assert -1 <= min(t["ais_kendall_tau_srl_pil"] for t in terms) <= 1
