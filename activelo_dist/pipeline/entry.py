"""The one entry layer under both surfaces: ``activelo`` commands (``cli/``) and ``ray job submit``
entrypoints (``jobs/``).

What a command or a job decides before it calls the pipeline lives here, not in the surface:
the config (defaults ← files ← overrides, then preflight), which sequences a step works on when
the user names none, the default Ray Train run name, and the one-line form of a known error.
Nothing here imports Ray, torch or MLflow at module level.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from activelo_dist.errors import ActiveLOError, ConfigError, DataError

if TYPE_CHECKING:
    from activelo_dist.config import Config


def load_config_checked(config_files: Sequence[str | Path], overrides: Sequence[str]) -> Config:
    """Defaults ← ``config_files`` (later win) ← ``overrides``, then preflight (storage writable,
    MLflow store usable) so a bad setting fails before any work starts."""
    from activelo_dist.config import load_config
    from activelo_dist.pipeline.preflight import preflight

    cfg = load_config([str(p) for p in config_files], list(overrides))
    preflight(cfg)
    return cfg


def parse_ids(text: str) -> list[str]:
    """``"a, b,,c"`` → ``["a", "b", "c"]``: a comma-separated id list as users type it."""
    return [s.strip() for s in text.split(",") if s.strip()]


def training_ids(catalog_path: str | Path, sequences: str | Sequence[str] = "") -> list[str]:
    """The sequences to train on: those named, else every pool sequence of the catalog."""
    from activelo_dist.data.catalog import Catalog

    ids = parse_ids(sequences) if isinstance(sequences, str) else [s for s in sequences if s]
    if not ids:
        ids = Catalog.read(catalog_path).pool().ids()
    if not ids:
        raise ConfigError(f"{catalog_path}: no sequences to train on (none named and no pool rows)")
    return ids


def training_run_name(ids: Sequence[str], init_checkpoint: str | Path | None, epochs: int) -> str:
    """The default Ray Train run name, ``train-<hash of sequences and start>-e<target epoch>``: the
    same command run again resumes the same run; other sequences or another start get another."""
    from activelo_dist.model.infer import read_checkpoint

    if epochs < 1:
        raise ConfigError(f"--epochs must be >= 1, got {epochs}")
    start = int(read_checkpoint(init_checkpoint).get("global_epoch", 0)) if init_checkpoint else 0
    h = hashlib.sha1(json.dumps([sorted(ids), str(init_checkpoint or "")]).encode()).hexdigest()[:8]
    return f"train-{h}-e{start + epochs}"


def unselected_pool_ids(catalog_path: str | Path, state_path: str | Path | None) -> list[str]:
    """Pool sequences of the catalog minus those a run state (``state.json``) already selected."""
    from activelo_dist.data.catalog import Catalog

    ids = Catalog.read(catalog_path).pool().ids()
    if not state_path:
        return ids
    try:
        selected = {str(e["sequence_id"]) for e in json.loads(Path(state_path).read_text())["selected"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{state_path}: not a readable run state with a 'selected' list ({exc})") from None
    return [i for i in ids if i not in selected]


def _oserror_line(exc: OSError) -> str:
    """``PermissionError: [Errno 13] …: 'x'`` → ``x: permission denied``: the file and what was wrong."""
    name = exc.filename if exc.filename is not None else ""
    what = exc.strerror.lower() if exc.strerror else str(exc)
    return f"{name}: {what}" if name else what


def error_line(exc: BaseException) -> str | None:
    """The one line a user sees for a known failure (credentials redacted), or None for a bug
    (whose traceback the surface keeps)."""
    from activelo_dist.redact import redact

    if isinstance(exc, ActiveLOError):
        cause = getattr(exc, "cause", None)  # a RayTaskError: the error raised inside the task/actor
        return f"error: {redact(cause if isinstance(cause, ActiveLOError) else exc)}"
    if isinstance(exc, OSError):  # permission denied, a directory where a file was expected, disk full, …
        return f"error: {redact(_oserror_line(exc))}"
    if isinstance(exc, UnicodeError):
        return f"error: {redact(' '.join(str(exc).split()))} (a file is not UTF-8 text)"
    return None
