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


def job_parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML config (repeatable; later files win)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override, e.g. --set train.lr=0.001 (repeatable)")
    return p


def load_checked_config(args: argparse.Namespace):
    """Defaults ← --config files ← --set; then preflight (storage and MLflow usable)."""
    from activelo_dist.config import load_config
    from activelo_dist.pipeline.preflight import preflight

    cfg = load_config(args.config, args.overrides)
    preflight(cfg)
    return cfg


def emit(summary: dict) -> None:
    """The job's result: one JSON line on stdout (the last line of the job log)."""
    print(json.dumps(summary, default=str, sort_keys=True), flush=True)


def run_job(main: Callable[[list[str] | None], dict], argv: list[str] | None = None) -> int:
    """Run ``main``; a known error (ActiveLOError) becomes one line on stderr and exit code 1."""
    from activelo_dist.errors import ActiveLOError

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        emit(main(argv))
    except ActiveLOError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        return 1
    return 0


def unselected_pool_ids(catalog_path: str, state_path: str | None) -> list[str]:
    """Pool sequences of the catalog minus those a run state (``state.json``) already selected."""
    from activelo_dist.data.catalog import Catalog
    from activelo_dist.errors import DataError

    ids = Catalog.read(catalog_path).pool().ids()
    if not state_path:
        return ids
    try:
        selected = {s["sequence_id"] for s in json.loads(Path(state_path).read_text())["selected"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{state_path}: not a readable run state with a 'selected' list ({exc})") from None
    return [i for i in ids if i not in selected]
