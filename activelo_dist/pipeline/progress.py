"""Progress of a long job, written by the driver actor and read by the console.

The driver actor runs the loop inside Ray, so it cannot draw on the user's terminal. It writes
``progress.json`` (atomically, on every phase change) into the experiment folder:
``{run, run_index, n_runs, round, n_rounds, phase, detail, train_dir, epoch_from, epoch_to,
steps_done, steps_total, started}``; while a pool is generated, ``phase="synth"`` with ``preset``,
``seq_done``, ``seq_total`` and the last sequence in ``detail``. The console (``cli/console.py``)
polls that file, and during training Ray Train's own ``checkpoint_manager_snapshot.json`` for the
epoch and loss reached.

Work that reports progress takes a ``ProgressSink``: this module's ``ProgressWriter`` (the file),
or the console's ``feed()`` when the work runs in the command's own process (``data synth``).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Protocol

from activelo_dist.data.outputs import temp_path

PROGRESS_FILE = "progress.json"


class ProgressSink(Protocol):
    """Where a long job reports its progress fields (the ones listed above)."""

    def update(self, **fields) -> None: ...


class ProgressWriter:
    """Phase updates of one job; cheap (one small JSON file), never raises."""

    def __init__(self, path: str | Path, steps_total: int = 0):
        self.path = Path(path)
        self.state: dict = {"started": time.time(), "steps_done": 0, "steps_total": int(steps_total)}

    def update(self, **fields) -> None:
        self.state.update(fields)
        self.state["t"] = time.time()
        tmp = temp_path(self.path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(self.state, default=str))
            os.replace(tmp, self.path)
        except OSError:  # progress is a courtesy; the job goes on
            tmp.unlink(missing_ok=True)

    def step_done(self) -> None:
        self.update(steps_done=int(self.state.get("steps_done", 0)) + 1)


def read_progress(path: str | Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def train_epoch(train_dir: str | Path) -> tuple[int, float] | None:
    """``(global epoch, loss)`` of the latest epoch Ray Train reported under ``train_dir``, if any."""
    try:
        snap = json.loads((Path(train_dir) / "checkpoint_manager_snapshot.json").read_text())
        m = (snap.get("latest_checkpoint_result") or {}).get("metrics") or {}
        return int(m["global_epoch"]), float(m.get("loss", float("nan")))
    except (OSError, ValueError, KeyError, TypeError):
        return None
