"""The persisted state of one run (strategy × seed): steps done, selections, checkpoint, costs.

``state.json`` in the run folder ``<strategy>-s<seed>/`` is written atomically after every step;
a job killed at any point and started again with the same config resumes after the last
completed step. ``pipeline/results.py`` reads these files (also ones committed long ago), so the
field names are a contract.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path

from activelo_dist.core.ais import cost_full, cost_remain, cost_train
from activelo_dist.data.outputs import temp_path


class Step(str, Enum):
    """The steps of a run; ``Step.TRAIN.at(2)`` is the key ``"train:2"`` kept in ``state.json``."""

    INIT = "init"
    TRAIN = "train"
    EVAL = "eval"
    SCORE = "score"
    SELECT = "select"

    def at(self, r: int | None = None) -> str:
        if self is Step.INIT:
            return self.value
        if r is None:
            raise ValueError(f"step {self.value} needs a round")
        return f"{self.value}:{int(r)}"


@dataclass
class SelectionEntry:
    """One selected sequence: the round it joined, why, and its score then (None: not scored)."""

    sequence_id: str
    round: int
    reason: str
    score: float | None = None

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> SelectionEntry:
        return cls(str(d["sequence_id"]), int(d["round"]), str(d["reason"]),
                   None if d.get("score") is None else float(d["score"]))


@dataclass
class RunState:
    strategy: str
    seed: int
    run_name: str
    mlflow_run_id: str | None = None
    selected: list[SelectionEntry] = field(default_factory=list)
    steps_done: list[str] = field(default_factory=list)
    checkpoint: str | None = None
    global_epoch: int = 0
    costs: dict = field(default_factory=lambda: {"sequence_epochs": 0, "sequence_passes_scored": 0,
                                                   "pairs_trained": 0, "pairs_scored": 0})
    rounds: list[dict] = field(default_factory=list)  # per round: metrics, wall times, budget, reuse
    finished: bool = False

    def done(self, step: str) -> bool:
        return step in self.steps_done

    def selected_ids(self) -> list[str]:
        return [s.sequence_id for s in self.selected]

    def selected_json(self, entries: list[SelectionEntry] | None = None) -> list[dict]:
        return [e.to_json() for e in (self.selected if entries is None else entries)]

    def history(self, r: int) -> list[list[str]]:
        """The selection history up to round r: per round k, the sorted ids selected by then."""
        return [sorted(s.sequence_id for s in self.selected if s.round <= k) for k in range(r + 1)]

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> RunState:
        d = dict(d)
        d["selected"] = [SelectionEntry.from_json(e) for e in d.get("selected", [])]
        return cls(**d)

    def round_record(self, r: int) -> dict:
        while len(self.rounds) <= r:
            self.rounds.append({"round": len(self.rounds), "wall_s": {}, "metrics": {}})
        return self.rounds[r]


def run_name(strategy: str, seed: int) -> str:
    """The run folder's name, ``<strategy>-s<seed>`` (``pipeline/results.py`` matches it)."""
    return f"{strategy}-s{seed}"


def save_state(state: RunState, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    tmp.write_text(json.dumps(state.to_json(), indent=1, default=float))
    os.replace(tmp, path)


def load_state(path: Path) -> RunState | None:
    if not path.is_file():
        return None
    return RunState.from_json(json.loads(path.read_text()))


def cost_metrics(state: RunState, n_pool: int, h: int, epochs_full: int, epochs_init: int, epochs_round: int,
                 r: int) -> dict:
    """The cost so far as measured (sequence-epochs, sequence-passes scored) beside the paper's
    L_full, L_train and L_remain for the same round (``core.ais``)."""
    n_init = sum(1 for s in state.selected if s.round == 0)
    return {
        "cost_sequence_epochs": state.costs["sequence_epochs"],
        "cost_sequence_passes_scored": state.costs["sequence_passes_scored"],
        "paper_L_full": cost_full(n_pool, epochs_full),
        "paper_L_train": cost_train(n_init, h, max(r - 1, 0), epochs_init, epochs_round) if r > 0
        else n_init * epochs_init,
        "paper_L_remain": cost_remain(n_pool, n_init, h, max(r - 1, 0)) if r > 0 else 0,
    }
