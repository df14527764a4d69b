"""Selection strategies: one registry, the same loop.

A strategy turns the round's score table into an order over the remaining sequences; the base
class owns ranking, ties (broken by sequence id, so results are reproducible) and NaN handling
(unscorable sequences go last).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.core.ais import sequence_score
from activelo_dist.errors import ConfigError

if TYPE_CHECKING:
    from activelo_dist.config import AISConfig


class Strategy(ABC):
    name = "base"
    needs_scores = True  # whether the round runs AIS scoring before selecting
    init_from_itss = True  # S_init from ITSS (else drawn at random)
    selects_all = False  # the 'full' row: whole pool, no rounds

    @abstractmethod
    def compute_score(self, scores: dict[str, np.ndarray], rng: np.random.Generator) -> np.ndarray:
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

    def select(self, ids: list[str], scores: dict[str, np.ndarray], h: int, rng: np.random.Generator) -> list[str]:
        return self.rank(ids, scores, rng)[:h]


class ActiveLO(Strategy):
    """SRL + PIL (Eq. 17)."""

    name = "activelo"

    def __init__(self, srl_weight: float = 1.0, pil_weight: float = 1.0, normalise: bool = True,
                 normalise_pil: bool | None = None):
        self.srl_weight, self.pil_weight, self.normalise = srl_weight, pil_weight, normalise
        self.normalise_pil = normalise_pil

    def compute_score(self, scores, rng):
        return sequence_score(scores["srl"], scores["pil"], self.srl_weight, self.pil_weight, self.normalise,
                              self.normalise_pil)


class SRLOnly(Strategy):
    name = "srl"

    def compute_score(self, scores, rng):
        return np.asarray(scores["srl"], dtype=np.float64)


class PILOnly(Strategy):
    name = "pil"

    def compute_score(self, scores, rng):
        return np.asarray(scores["pil"], dtype=np.float64)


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
