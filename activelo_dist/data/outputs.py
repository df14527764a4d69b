"""Output files of a command: checked before any work, replaced only atomically.

``check_output(path, command, inputs=…, force=…)`` runs before a command computes anything:

- an output that is one of the command's inputs is refused (``itss --catalog X --out X``);
- a directory where a file is expected is refused;
- an existing file is replaced only when this command wrote it (its stamp says so: the
  ``written_by`` key of a JSON object, ``activelo.written_by`` in Parquet metadata) or with
  ``--force``; anything else (notes.txt, a catalog given to ``itss --out``) is left alone;
- the folder is created and a probe file written and removed, so an unwritable location fails
  now, not after the features are computed.

Writers then go through ``atomic_write_bytes`` / ``atomic_write_text`` (a temporary file in the
same folder, then ``os.replace``), so a reader never sees half a file and a failed write leaves
the old one.
"""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Iterable
from pathlib import Path

from activelo_dist.errors import StorageError

STAMP_KEY = "written_by"
PARQUET_STAMP_KEY = b"activelo.written_by"
_SNIFF_BYTES = 64 << 20  # JSON outputs larger than this are not opened to look for the stamp


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def written_by(path: str | Path) -> str | None:
    """The command that wrote ``path`` (its stamp), or None for a file without one."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
        if head == b"PAR1":
            import pyarrow.parquet as pq

            meta = pq.read_schema(path).metadata or {}
            stamp = meta.get(PARQUET_STAMP_KEY)
            return stamp.decode() if stamp else None
        if path.stat().st_size > _SNIFF_BYTES:
            return None
        obj = json.loads(path.read_bytes().decode("utf-8"))
    except Exception:  # unreadable, not JSON, not Parquet: not ours
        return None
    stamp = obj.get(STAMP_KEY) if isinstance(obj, dict) else None
    return stamp if isinstance(stamp, str) else None


def folder_write_error(folder: Path, prefix: str = ".activelo-probe") -> tuple[str, OSError] | None:
    """Create ``folder`` and write + remove a probe file there: ``None``, or ``("create" | "write", error)``."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return "create", exc
    probe = folder / f"{prefix}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        with open(probe, "wb") as f:
            f.write(b"ok")
        probe.unlink()
    except OSError as exc:
        return "write", exc
    return None


def probe_writable(folder: Path, what: str) -> None:
    """Create ``folder`` and write + remove a probe file there; StorageError naming it otherwise."""
    err = folder_write_error(folder)
    if err is None:
        return
    step, exc = err
    if step == "create":
        raise StorageError(f"{folder}: cannot create the folder for {what} ({exc.strerror or exc})") from None
    raise StorageError(f"{folder}: not writable, cannot write {what} there ({exc.strerror or exc})") from None


def check_output(path: str | Path, command: str, inputs: Iterable[str | Path | None] = (), force: bool = False,
                 what: str = "--out") -> Path:
    """Refuse a bad output location before any work (see the module docstring); returns the path."""
    path = Path(path).expanduser()
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp).expanduser()
        if path.resolve() == inp.resolve() or _same_file(path, inp):
            raise StorageError(f"{path}: {what} is also an input of this command ({inp}); choose another output file")
    if path.is_dir():
        raise StorageError(f"{path}: {what} is a directory; give a file name (e.g. {path / 'out.json'})")
    if path.exists() or path.is_symlink():
        stamp = written_by(path)
        if stamp != command and not force:
            who = f"written by '{stamp}'" if stamp else "not written by activelo"
            raise StorageError(f"{path}: {what} exists and was {who}, not by '{command}'; "
                               "remove it, choose another file, or pass --force to replace it")
    probe_writable(path.parent, f"{what} {path.name}")
    return path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to a temporary file beside ``path`` and rename it over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise StorageError(f"{path}: cannot write ({exc.strerror or exc})") from None
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(obj):
    """``obj`` with non-finite floats as None (strict JSON has no inf/NaN) and numpy scalars as numbers."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", None) == 0:
        return json_safe(obj.item())
    return obj


def write_json(path: str | Path, obj: dict, command: str) -> Path:
    """A JSON output stamped with the command that wrote it, written atomically."""
    return atomic_write_text(path, json.dumps({STAMP_KEY: command, **json_safe(obj)}, indent=2, allow_nan=False))
