"""Selection strategies: one registry, the same loop, and Eq. 17 written once (``eq17``).

A strategy turns the round's score table into an order over the remaining sequences; the base
class owns ranking, ties (broken by sequence id, so results are reproducible) and NaN handling
(unscorable sequences go last), and ``select_top`` is what the driver calls each round. What a
strategy needs is declared as class attributes: ``needs_scores`` (AIS scoring before selecting),
``needs_ground_truth`` (its scores read the pool's poses: only the diagnostic ``oracle``),
``init_from_itss`` (S_init from ITSS, else drawn at random per seed from ``itss.domain``),
``init_only`` (the 9 % set and no rounds: the ITSS ablation), ``selects_all`` (the full pool, no
rounds) and ``diagnostic`` (a control, never a default; tables mark it).

Eq. 17 (``eq17``) is the one combination of the two AIS terms: the selection of ``activelo``,
``srl`` and ``pil`` and the scores table's ``combined`` column both call it. SRL (m) and PIL
(unit-free) live on unrelated scales with unrelated shapes (PIL: a bulk of numerically consistent
sequences near 0 and a tail), so each term becomes its mid-rank percentile over the sequences
scored that round before the weighted sum; PIL values below ``pil_floor`` count as equal (they tie
instead of being ordered by float noise). SRL-only and PIL-only are the weights (1, 0) and (0, 1).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.errors import ConfigError

if TYPE_CHECKING:
    from activelo_dist.config import AISConfig

# PIL below this is the net's numerical resolution, not a measurement (docs/active_loop.md)
PIL_FLOOR = 1e-3


def midrank_percentile(x: np.ndarray, floor: float | None = None) -> np.ndarray:
    """Each finite value's mid-rank percentile in (0, 1) among the finite values (ties share their
    mid-rank); values below ``floor`` are tied at the floor; non-finite values stay NaN."""
    from scipy.stats import rankdata

    x = np.asarray(x, dtype=np.float64)
    out = np.full(x.shape, np.nan)
    ok = np.isfinite(x)
    n = int(ok.sum())
    if n:
        v = x[ok] if floor is None else np.maximum(x[ok], float(floor))
        out[ok] = (rankdata(v, method="average") - 0.5) / n
    return out


def eq17(srl: np.ndarray, pil: np.ndarray, srl_weight: float = 1.0, pil_weight: float = 1.0,
         pil_floor: float = PIL_FLOOR) -> np.ndarray:
    """Eq. 17 per sequence: ``α·pct(SRL) + β·pct(max(PIL, floor))`` (mid-rank percentiles).

    The paper's ``(1/n)(α Σ SRL + β Σ PIL)`` adds quantities in metres and in rad² + m²; a
    percentile makes each term scale-free, so α and β weigh ranks, and (1, 0) / (0, 1) order
    exactly as SRL / PIL alone (PIL's sub-floor bulk tied). A term with weight 0 is left out
    (its NaN does not matter); a NaN in a weighted term gives NaN (ranked last).
    """
    srl = np.asarray(srl, dtype=np.float64)
    total = np.zeros(len(srl))
    if srl_weight:
        total = total + float(srl_weight) * midrank_percentile(srl)
    if pil_weight:
        total = total + float(pil_weight) * midrank_percentile(pil, pil_floor)
    return total


def top_h(ids, s: np.ndarray, h: int) -> set[str]:
    """The ids of the best ``h`` by score (the strategies' order: NaN last, ties by id)."""
    order = Strategy.rank_order_of(ids, s)[: max(int(h), 0)]
    if isinstance(ids, (pa.Array, pa.ChunkedArray)):
        return set(ids.take(pa.array(order, pa.int64())).to_pylist())
    return {str(ids[i]) for i in order}


def term_diagnostics(scores: dict[str, np.ndarray], h: int, ais_cfg: AISConfig | None = None) -> dict[str, float]:
    """Do both terms act? |top-h(ActiveLO) \\ top-h(SRL)|, |top-h(ActiveLO) \\ top-h(PIL)|, Kendall τ(SRL, PIL)
    and the share of PIL below the floor, on one round's score table."""
    from scipy.stats import kendalltau

    ids = scores["sequence_id"]
    act, srl, pil = (get_strategy(n, ais_cfg) for n in ("activelo", "srl", "pil"))
    t_act = top_h(ids, act.compute_score(scores, None), h)
    t_srl = top_h(ids, srl.compute_score(scores, None), h)
    t_pil = top_h(ids, pil.compute_score(scores, None), h)
    floor = PIL_FLOOR if ais_cfg is None else ais_cfg.pil_floor
    s, p = np.asarray(scores["srl"], np.float64), np.asarray(scores["pil"], np.float64)
    ok = np.isfinite(s) & np.isfinite(p)
    tau = float(kendalltau(s[ok], np.maximum(p[ok], floor)).statistic) if ok.sum() > 1 else float("nan")
    return {"ais_top_h_not_in_srl": float(len(t_act - t_srl)), "ais_top_h_not_in_pil": float(len(t_act - t_pil)),
            "ais_kendall_tau_srl_pil": tau,
            "ais_pil_below_floor": float(np.mean(p[ok] < floor)) if ok.any() else float("nan")}


class Strategy(ABC):
    name = "base"
    needs_scores = True  # whether the round runs AIS scoring before selecting
    needs_ground_truth = False  # its scores read the pool's poses (the oracle only; never AIS)
    # its oracle scores carry the val-gradient gain (oracle_gain only): False, or the val objective
    # the gain descends, "pooled" or "log_sequence" (model/oracle.py)
    needs_val_gradient: bool | str = False
    init_from_itss = True  # S_init from ITSS (else drawn at random from itss.domain)
    init_only = False  # the initial set and no rounds (the ITSS ablation at 9 %)
    selects_all = False  # the 'full' row: whole pool, no rounds
    diagnostic = False  # a control, never a default: every table marks it
    catalog_columns: tuple[str, ...] = ()  # catalog columns its scores read (a strategy without AIS scores)

    @abstractmethod
    def compute_score(self, scores: dict[str, np.ndarray], rng: np.random.Generator | None) -> np.ndarray:
        """Higher = more worth training on. ``scores`` holds numpy columns of the round's table."""

    def rank(self, ids: list[str], scores: dict[str, np.ndarray], rng: np.random.Generator) -> list[str]:
        """Sequence ids, best first: higher score first, NaN last, ties by id."""
        return self.rank_scores(ids, self.compute_score(scores, rng))

    def rank_scores(self, ids: list[str], s: np.ndarray) -> list[str]:
        order = self.rank_order(ids, s)
        return [ids[i] for i in order]

    def rank_order(self, ids, s: np.ndarray) -> np.ndarray:
        """Indices into ``ids``, best first (higher score, NaN last, ties by id).

        Columnar (one arrow sort over (key, id)), so ``ids`` may be a pyarrow array of a million
        ids without turning them into Python strings; the same order as sorting the id strings.
        """
        s = np.asarray(s, dtype=np.float64)
        if len(s) != len(ids):
            raise ValueError(f"{self.name}: {len(s)} scores for {len(ids)} sequences")
        return Strategy.rank_order_of(ids, s)

    @staticmethod
    def rank_order_of(ids, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        key = np.where(np.isfinite(s), -s, np.inf)
        ids_arr = ids if isinstance(ids, (pa.Array, pa.ChunkedArray)) else pa.array([str(i) for i in ids], pa.string())
        table = pa.table({"key": key, "id": ids_arr})
        return pc.sort_indices(table, sort_keys=[("key", "ascending"), ("id", "ascending")]).to_numpy()

    def select_top(self, ids, scores: dict[str, np.ndarray], h: int,
                   rng: np.random.Generator | None) -> tuple[np.ndarray, np.ndarray]:
        """The round's choice: indices into ``ids`` of the best ``h`` (best first) and every score."""
        s = self.compute_score(scores, rng) if len(ids) else np.zeros(0)
        return self.rank_order(ids, s)[: max(int(h), 0)], s

    def select(self, ids: list[str], scores: dict[str, np.ndarray], h: int, rng: np.random.Generator) -> list[str]:
        top, _ = self.select_top(ids, scores, h, rng)
        return [ids[i] for i in top]


class ScoreColumn(Strategy):
    """Rank by one column of the score table."""

    column = ""

    def compute_score(self, scores, rng):
        return np.asarray(scores[self.column], dtype=np.float64)


class ActiveLO(Strategy):
    """Eq. 17 (``eq17``): ``srl_weight · pct(SRL) + pil_weight · pct(max(PIL, floor))``."""

    name = "activelo"

    def __init__(self, srl_weight: float = 1.0, pil_weight: float = 1.0, pil_floor: float = PIL_FLOOR):
        if srl_weight < 0 or pil_weight < 0 or srl_weight + pil_weight <= 0:
            raise ConfigError(f"ais: srl_weight {srl_weight} and pil_weight {pil_weight} must be >= 0, not both 0")
        self.srl_weight, self.pil_weight, self.pil_floor = float(srl_weight), float(pil_weight), float(pil_floor)

    def compute_score(self, scores, rng):
        return eq17(scores["srl"], scores["pil"], self.srl_weight, self.pil_weight, self.pil_floor)


class SRLOnly(ActiveLO):
    """Eq. 17 with weights (1, 0): SRL's order."""

    name = "srl"

    def __init__(self, pil_floor: float = PIL_FLOOR):
        super().__init__(1.0, 0.0, pil_floor)


class PILOnly(ActiveLO):
    """Eq. 17 with weights (0, 1): PIL's order, the sub-floor bulk tied (then by id)."""

    name = "pil"

    def __init__(self, pil_floor: float = PIL_FLOOR):
        super().__init__(0.0, 1.0, pil_floor)


class Oracle(ScoreColumn):
    """Positive control: the current model's true pose error on each remaining sequence (ground
    truth; ``pipeline/oracle.py``), largest first. Diagnostic only: never a default, and the only
    strategy whose scores read the pool's poses."""

    name = "oracle"
    column = "oracle_error"
    needs_ground_truth = True
    diagnostic = True


class OracleReducible(Oracle):
    """Positive control, second form: the distance from the current model's prediction to the training
    loss's own minimiser (started at the truth; ``model/oracle.py``), largest first: the error that
    training on a sequence can remove, without the loss's own bias that ``oracle`` counts as error
    to learn. Diagnostic only, like ``oracle``."""

    name = "oracle_reducible"
    column = "oracle_reducible_m"


class OracleRotation(Oracle):
    """Positive control, third form: the current model's true rotation error (deg per pair; ground
    truth), largest first. The test metric is drift over 100-800 m, where a systematic rotation
    error of ``e`` rad per frame of ``d`` m adds up to ~``e L / (2 d)`` to t_rel over ``L`` m and a
    translation error ``e_t`` only ``e_t / d``: at the benchmark pool's median errors (0.025 deg and
    5 mm per ~1 m pair) up to ~2 % against 0.5 % over 100 m. After the first round this ranking is
    nearly independent of ``oracle``'s (Spearman ~0.05 on the oracle's own score tables).
    Diagnostic only."""

    name = "oracle_rotation"
    column = "oracle_r_err_deg"


class OracleGain(Oracle):
    """Positive control, fourth form: what training on a sequence would do to the true pose error on
    the val split, to first order: the cosine of the val error's gradient and the sequence's
    training-loss gradient (``model/oracle.py``), largest first. It ranks by what a sequence teaches
    the current model, where the other forms rank by how wrong the model is on it (on this benchmark
    those tie or trail random: docs/results.md). Reads the pool's and the val split's poses, never
    the test split's. Diagnostic only."""

    name = "oracle_gain"
    column = "oracle_gain"
    needs_val_gradient = "pooled"


class OracleGainLog(OracleGain):
    """``oracle_gain`` against the benchmark's own endpoint on val: the mean over val sequences of the
    log of each one's error, so a sequence the model already does well on counts as much as one it
    does badly on (the pooled error is ruled by the few worst val sequences). Diagnostic only."""

    name = "oracle_gain_log"
    needs_val_gradient = "log_sequence"


class SnowFirst(ScoreColumn):
    """Positive control from metadata: the catalog's ``snow_rate`` (mm/h), heaviest first. It needs no
    model and no scoring, and reads what a team with raw drives does not have (the generator's
    weather), so it is diagnostic only. Chosen on the val split: from a shared round-0 model the ten
    heaviest-snow pool sequences trained a better model than each of six random draws of ten
    (docs/results.md "Piece 13")."""

    name = "snow_first"
    column = "snow_rate"
    needs_scores = False
    catalog_columns = ("snow_rate",)
    diagnostic = True


class RandomSelection(Strategy):
    """Seeded uniform choice added to the same ITSS initial set as ActiveLO (the paper's Random rows)."""

    name = "random"
    needs_scores = False

    def compute_score(self, scores, rng):
        return rng.random(len(scores["sequence_id"]))


class RandomInit(RandomSelection):
    """The ITSS ablation (the paper's Table II): the 9 % set drawn at random (seeded) from
    ``itss.domain``, trained and evaluated, no rounds."""

    name = "random_init"
    init_from_itss = False
    init_only = True


class FullPool(Strategy):
    """The paper's 100 % row: the whole pool, trained once for epochs_full."""

    name = "full"
    needs_scores = False
    selects_all = True

    def compute_score(self, scores, rng):
        return np.zeros(len(scores["sequence_id"]))


STRATEGIES: dict[str, type[Strategy]] = {
    "activelo": ActiveLO,
    "srl": SRLOnly,
    "pil": PILOnly,
    "random": RandomSelection,
    "random_init": RandomInit,
    "full": FullPool,
    "oracle": Oracle,
    "oracle_reducible": OracleReducible,
    "oracle_rotation": OracleRotation,
    "oracle_gain": OracleGain,
    "oracle_gain_log": OracleGainLog,
    "snow_first": SnowFirst,
}


def get_strategy(name: str, ais_cfg: AISConfig | None = None) -> Strategy:
    """Factory: unpack the AIS section into plain arguments."""
    if name not in STRATEGIES:
        raise ConfigError(f"strategy.names: unknown strategy {name!r}; choose from {sorted(STRATEGIES)}")
    floor = PIL_FLOOR if ais_cfg is None else ais_cfg.pil_floor
    if name == "activelo":
        return ActiveLO(1.0, 1.0, floor) if ais_cfg is None else ActiveLO(ais_cfg.srl_weight, ais_cfg.pil_weight, floor)
    if name in ("srl", "pil"):
        return STRATEGIES[name](floor)  # type: ignore[call-arg]
    return STRATEGIES[name]()
