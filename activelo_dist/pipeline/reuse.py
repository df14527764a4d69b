"""One content-addressed store for work that several runs of a job compute alike.

Runs that would compute the very same thing reuse it (``strategy.share_training``): activelo, srl,
pil and random start from the same ITSS set, so for a seed they share their round-0 model, its
evaluation and (all but random) its scores. Every entry is named by a digest of everything that
determines it, so an entry is found again exactly when the computation would be repeated:

| kind       | key: a digest of                                                | entry under ``<root>/shared_training/`` |
|------------|-----------------------------------------------------------------|------------------------------------------|
| training   | selection history, epoch schedule, seed, model/train/preprocessing settings, catalog | ``<key>.json`` (a ``TrainResult``) |
| evaluation | the training key, the evaluation settings and catalog           | ``eval-<key>/`` (``done.json`` last)    |
| scores     | the training key, run seed, round, AIS settings, remaining pool | ``scores-<key>.parquet``                |

(The entry names are those older storage roots hold, so they resume and reuse, and
``pipeline/results.py`` finds shared evaluations there.) Beside each entry ``<entry>.from.json``
names the run and round that computed it. ``ReuseStore.take`` says once, in the log and on the
progress line, what a run reused from where; when the histories of two strategies coincide past
round 0 (srl picked what activelo picked), it says that from then on the run *is* the other run's.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.data.outputs import temp_path

logger = logging.getLogger(__name__)

STORE_DIR = "shared_training"


def _digest(obj: dict, n: int) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:n]


def training_key(history: list[list[str]], schedule: list[int], seed: int, full: bool, cfg_dict: dict,
                 catalog_path: Path) -> str:
    """A training result: the selection history and epoch schedule up to its round, and what else shapes it."""
    return _digest({"h": history, "e": schedule, "seed": seed, "full": full, "model": cfg_dict["model"],
                    "train": cfg_dict["train"], "pre": cfg_dict["preprocessing"], "cat": str(catalog_path)}, 16)


def evaluation_key(cfg_dict: dict, catalog_path: Path) -> str:
    """An evaluation's inputs beside the predictor: the catalog and the evaluation settings."""
    return _digest({"ev": cfg_dict["evaluation"], "cat": str(catalog_path)}, 10)


def scores_key(train_key: str, seed: int, r: int, cfg_dict: dict, oracle: bool, remaining: pa.Array,
               gain: bool | str = False) -> str:
    """A score table: the model, the run seed (AIS augmentations), round, AIS settings and the remaining pool
    (an oracle table, with its reducible error since version 2, also the loss settings it minimised;
    one with the val-gradient gain, ``gain`` (True or "pooled"; "log_sequence" another), is another table)."""
    h = hashlib.sha256()
    gain_tag = {} if not gain else {"gain": 1} if gain in (True, "pooled") else {"gain": 1, "objective": str(gain)}
    tag = {"v": 2, "train": cfg_dict["train"], **gain_tag} if oracle else False
    h.update(json.dumps({"k": train_key, "seed": seed, "r": r, "ais": cfg_dict["ais"], "oracle": tag},
                        sort_keys=True).encode())
    ids = remaining.take(pc.sort_indices(remaining)).cast(pa.large_string())  # order-free digest, columnar
    for buf in ids.buffers()[1:]:
        h.update(memoryview(buf))
    return h.hexdigest()[:16]


_NAMES = {"training": "{}.json", "evaluation": "eval-{}", "scores": "scores-{}.parquet"}


@dataclass(frozen=True)
class Hit:
    """A reused entry: where it is and who computed it (``producer`` is "" for entries older than the record)."""

    path: Path
    producer: str
    producer_round: int | None
    producer_strategy: str


class ReuseStore:
    """``<root>/shared_training/``; with ``enabled`` False nothing is looked up or kept."""

    def __init__(self, root: Path, enabled: bool):
        self.dir = Path(root) / STORE_DIR
        self.enabled = bool(enabled)

    def path(self, kind: str, key: str) -> Path:
        return self.dir / _NAMES[kind].format(key)

    def find(self, kind: str, key: str | None) -> Hit | None:
        """The stored entry of ``kind`` for ``key`` (an evaluation counts once its ``done.json`` is there)."""
        if not (self.enabled and key):
            return None
        p = self.path(kind, key)
        if not (p / "done.json" if kind == "evaluation" else p).is_file():
            return None
        try:
            src = json.loads(p.with_name(p.name + ".from.json").read_text())
        except (OSError, ValueError):
            src = {}
        return Hit(p, str(src.get("run", "")), src.get("round"), str(src.get("strategy", "")))

    def put_json(self, kind: str, key: str, obj: dict, producer: tuple[str, str, int]) -> None:
        """Keep a JSON entry (a training result)."""
        if self.enabled:
            p = self.path(kind, key)
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp = temp_path(p)
            tmp.write_text(json.dumps(obj, default=float))
            os.replace(tmp, p)
            self._record(p, producer)

    def put_file(self, kind: str, key: str, write, producer: tuple[str, str, int]) -> None:
        """Keep a file entry; ``write(path)`` writes it atomically (a score table)."""
        if self.enabled:
            p = self.path(kind, key)
            write(p)
            self._record(p, producer)

    def put_folder(self, kind: str, key: str, src: Path, done: dict, producer: tuple[str, str, int]) -> None:
        """Keep a copy of the folder ``src`` with ``done.json`` (the result) written last (an evaluation)."""
        if not self.enabled:
            return
        dst = self.path(kind, key)
        tmp = dst.with_name(dst.name + f".{os.getpid()}.tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        if src.is_dir():
            shutil.copytree(src, tmp)
        else:
            tmp.mkdir(parents=True)
        (tmp / "done.json").write_text(json.dumps(done, default=float))
        if dst.exists():
            shutil.rmtree(dst)
        os.replace(tmp, dst)
        self._record(dst, producer)

    def _record(self, p: Path, producer: tuple[str, str, int]) -> None:
        run, strategy, r = producer
        src = p.with_name(p.name + ".from.json")
        tmp = temp_path(src)
        tmp.write_text(json.dumps({"run": run, "strategy": strategy, "round": int(r)}))
        os.replace(tmp, src)


def reuse_line(r: int, what: Sequence[str], hit: Hit, strategy: str) -> str:
    """The one line that says what a run reused from where (logged, and shown on the progress line)."""
    src = f"{hit.producer} round {hit.producer_round}" if hit.producer else "an earlier run"
    line = f"round {r}: reused {', '.join(what)} from {src} ({hit.path.parent.name}/{hit.path.name})"
    if r > 0 and hit.producer_strategy and hit.producer_strategy != strategy and "training" in what:
        line += (f"; its selections through round {r} equal {hit.producer}'s, so from here on it trains "
                 f"{hit.producer}'s model")
    return line


def reuse_summary(rounds: list[dict]) -> str:
    """One line for a finished run: per round, the steps it reused and whose they were ("" if none)."""
    parts = []
    for rec in rounds:
        by_src: dict[str, list[str]] = {}
        for step, src in (rec.get("reused") or {}).items():
            by_src.setdefault(src, []).append(step)
        parts += [f"round {rec.get('round')} {', '.join(steps)} from {src}" for src, steps in by_src.items()]
    return "reused " + "; ".join(parts) if parts else ""
