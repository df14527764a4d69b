"""Selection strategies: one registry, the same loop.

A strategy turns the round's score table into an order over the remaining sequences; the base
class owns ranking, ties (broken by sequence id, so results are reproducible) and NaN handling
(unscorable sequences go last), and ``select_top`` is what the driver calls each round. What a
strategy needs is declared as class attributes: ``needs_scores`` (AIS scoring before selecting),
``init_from_itss`` (S_init from ITSS, else drawn at random per seed), ``selects_all`` (the full pool,
no rounds). Strategies compose (as baal's ``CombineHeuristics``): ``Combine`` is a weighted sum of
other strategies' scores, each optionally divided by its median; ActiveLO (Eq. 17) is
``Combine([SRL, PIL])``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.core.ais import median_normalise
from activelo_dist.errors import ConfigError

if TYPE_CHECKING:
    from activelo_dist.config import AISConfig


class Strategy(ABC):
    name = "base"
    needs_scores = True  # whether the round runs AIS scoring before selecting
    init_from_itss = True  # S_init from ITSS (else drawn at random)
    selects_all = False  # the 'full' row: whole pool, no rounds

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
    """Rank by one column of the AIS score table."""

    column = ""

    def compute_score(self, scores, rng):
        return np.asarray(scores[self.column], dtype=np.float64)


class SRLOnly(ScoreColumn):
    name = "srl"
    column = "srl"


class PILOnly(ScoreColumn):
    name = "pil"
    column = "pil"


class Combine(Strategy):
    """Weighted sum of other strategies' scores; ``normalise[i]``: divide part i by its median first."""

    name = "combine"

    def __init__(self, parts: list[Strategy], weights: list[float], normalise: list[bool] | None = None):
        if len(parts) != len(weights) or (normalise is not None and len(normalise) != len(parts)):
            raise ValueError("Combine: one weight (and one normalise flag) per part")
        self.parts, self.weights = list(parts), [float(w) for w in weights]
        self.normalise = list(normalise) if normalise is not None else [False] * len(parts)
        self.needs_scores = any(p.needs_scores for p in self.parts)

    def compute_score(self, scores, rng):
        total = None
        for part, w, norm in zip(self.parts, self.weights, self.normalise, strict=True):
            s = part.compute_score(scores, rng)
            term = w * (median_normalise(s) if norm else s)
            total = term if total is None else total + term
        return np.zeros(len(scores["sequence_id"])) if total is None else total


class ActiveLO(Combine):
    """SRL + PIL (Eq. 17): ``srl_weight · SRL / median + pil_weight · PIL [/ median]``."""

    name = "activelo"

    def __init__(self, srl_weight: float = 1.0, pil_weight: float = 1.0, normalise: bool = True,
                 normalise_pil: bool | None = None):
        super().__init__([SRLOnly(), PILOnly()], [srl_weight, pil_weight],
                         [normalise, normalise if normalise_pil is None else normalise_pil])
        self.srl_weight, self.pil_weight = float(srl_weight), float(pil_weight)


class RandomSelection(Strategy):
    """Seeded uniform choice; also draws the initial set at random (the paper's Random rows)."""

    name = "random"
    needs_scores = False
    init_from_itss = False

    def compute_score(self, scores, rng):
        return rng.random(len(scores["sequence_id"]))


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
    "full": FullPool,
}


def get_strategy(name: str, ais_cfg: AISConfig | None = None) -> Strategy:
    """Factory: unpack the AIS section into plain arguments."""
    if name not in STRATEGIES:
        raise ConfigError(f"strategy.names: unknown strategy {name!r}; choose from {sorted(STRATEGIES)}")
    if name == "activelo" and ais_cfg is not None:
        return ActiveLO(ais_cfg.srl_weight, ais_cfg.pil_weight, ais_cfg.normalise,
                        ais_cfg.normalise and ais_cfg.pil_normalise == "none")
    return STRATEGIES[name]()
