"""What a run has done so far, in words, read from the run folders' ``state.json``.

``run_lines(cfg)`` gives one line per strategy × seed that has started ("activelo-s0: rounds 0-1
done, resuming at round 2", "random-s0: finished"); ``all_finished(cfg)`` says whether a rerun
has nothing to do; ``interrupted_line(cfg, argv)`` is what Ctrl-C prints: what was finished and
saved, and the command that resumes. Plain JSON reading: no Ray, no MLflow.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from activelo_dist.config import Config


def _plan(cfg: Config) -> list[str]:
    return [f"{name}-s{seed}" for seed in cfg.strategy.seeds for name in cfg.strategy.names]


def _state(run_dir: Path) -> dict | None:
    try:
        d = json.loads((run_dir / "state.json").read_text())
        return d if isinstance(d, dict) else None
    except (OSError, ValueError):
        return None


def run_line(name: str, st: dict | None) -> str | None:
    """One run's progress in words, or None when it has not started."""
    if not st or not st.get("steps_done"):
        return None
    if st.get("finished"):
        return f"{name}: finished"
    steps = [str(s) for s in st["steps_done"]]
    done_rounds = sorted({int(s.split(":")[1]) for s in steps if s.startswith("select:")})
    if done_rounds:
        k = done_rounds[-1]
        return f"{name}: rounds 0-{k} done, resuming at round {k + 1}" if k else \
            f"{name}: round 0 done, resuming at round 1"
    return f"{name}: {', '.join(steps)} done, resuming in round 0"


def run_lines(cfg: Config) -> list[str]:
    exp = cfg.experiment_dir()
    return [ln for name in _plan(cfg) if (ln := run_line(name, _state(exp / name)))]


def all_finished(cfg: Config) -> bool:
    exp = cfg.experiment_dir()
    states = [_state(exp / name) for name in _plan(cfg)]
    return bool(states) and all(s is not None and s.get("finished") for s in states)


def interrupted_line(cfg: Config, argv: list[str]) -> str:
    done = run_lines(cfg)
    what = "; ".join(done) if done else "no step finished yet"
    cmd = "activelo " + shlex.join(argv)
    return f"interrupted: {what} (saved in {cfg.experiment_dir()}); resume with: {cmd}"
