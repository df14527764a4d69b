"""Shared bits of the ``ray job submit`` entrypoints: arguments, config, preflight, summary line.

Jobs run as scripts with the submitted working dir as cwd (``python jobs/<name>.py``); the
repo root goes on ``sys.path`` so ``activelo_dist`` imports even where the package is not
installed (the cluster image installs it anyway).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from activelo_dist.pipeline.entry import parse_ids, unselected_pool_ids  # noqa: E402  (the shared entry layer)

__all__ = ["emit", "job_parser", "load_checked_config", "parse_ids", "run_job", "unselected_pool_ids"]


def job_parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML config (repeatable; later files win)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override, e.g. --set train.lr=0.001 (repeatable)")
    return p


def load_checked_config(args: argparse.Namespace):
    """Defaults ← --config files ← --set; then preflight (storage and MLflow usable)."""
    from activelo_dist.pipeline.entry import load_config_checked

    return load_config_checked(args.config, args.overrides)


def emit(summary: dict) -> None:
    """The job's result: one JSON line on stdout (the last line of the job log)."""
    print(json.dumps(summary, default=str, sort_keys=True), flush=True)


def run_job(main: Callable[[list[str] | None], dict], argv: list[str] | None = None) -> int:
    """Run ``main``; a known failure becomes the same one line on stderr as the ``activelo``
    commands print (``pipeline.entry.error_line``) and exit code 1; a bug keeps its traceback."""
    from activelo_dist.pipeline.entry import error_line

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        emit(main(argv))
    except Exception as exc:
        line = error_line(exc)
        if line is None:
            raise
        print(line, file=sys.stderr, flush=True)
        return 1
    return 0
