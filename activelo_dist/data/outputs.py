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
the old one. Temporary names are unique (``temp_path``: ``tempfile.mkstemp``, created with
``O_EXCL``, so a symlink planted at the name is never followed) and renamed into place.

Inputs are never outputs: ``check_not_dataset`` refuses an output inside a dataset root's
``poses/`` or ``sequences/`` (the catalog's ground truth, scans, calib, times), even with
``--force``; ``check_output_dir`` checks a folder output (``--poses-out``) before any work;
``claim_folder`` lets a command write into an existing folder only where it (or the command named
in ``accept``) wrote before, recorded in the folder's ``.activelo-written-by.json``.
"""

from __future__ import annotations

import json
import os
import tempfile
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


DATASET_PARTS = ("poses", "sequences")  # a KITTI root's inputs: ground truth; scans, calib, times


def dataset_roots(catalog: str | Path | None) -> list[Path]:
    """The dataset roots (``root`` column) of a catalog; [] when it cannot be read (the command
    that reads it then fails with its own message)."""
    if catalog is None:
        return []
    try:
        import pyarrow.compute as pc

        from activelo_dist.data.catalog import read_catalog

        col = read_catalog(catalog).column("root")
        return [Path(str(r)) for r in pc.unique(col).to_pylist() if r]
    except Exception:  # noqa: BLE001  unreadable catalog: reported by the command itself
        return []


def check_not_dataset(path: str | Path, roots: Iterable[str | Path], what: str = "--out") -> None:
    """StorageError when ``path`` resolves into a dataset root's ``poses/`` or ``sequences/``
    (no ``--force`` overrides this: the files there are the inputs)."""
    p = Path(path).expanduser().resolve()
    for root in roots:
        r = Path(root).expanduser().resolve()
        for part in DATASET_PARTS:
            prot = r / part
            if p == prot or prot in p.parents:
                raise StorageError(f"{path}: {what} is inside the dataset root {r} ({part}/ holds the input data "
                                   "of the catalog); write it elsewhere (--force does not override this)")


def check_output_dir(path: str | Path, what: str, roots: Iterable[str | Path] = ()) -> Path:
    """A folder output checked before any work: not inside a dataset root, not a file, writable."""
    path = Path(path).expanduser()
    check_not_dataset(path, roots, what)
    if path.exists() and not path.is_dir():
        raise StorageError(f"{path}: {what} exists and is not a folder; give a folder")
    probe_writable(path, what)
    return path


FOLDER_STAMP = ".activelo-written-by.json"


def claim_folder(folder: str | Path, command: str, force: bool = False, files: Iterable[str] | None = None,
                 accept: Iterable[str] = (), what: str = "--out") -> Path:
    """Before any work: ``command`` may write into ``folder`` only where it wrote before.

    The folder's ``.activelo-written-by.json`` lists the commands that wrote there. Without it (or
    without ``command``/``accept`` in it), existing ``files`` (every entry when ``files`` is None)
    that carry no stamp of ``command``/``accept`` are the user's: StorageError unless ``force``.
    The folder is then checked writable and the stamp recorded."""
    folder = Path(folder).expanduser()
    ours = {command, *accept}
    if folder.exists() and not folder.is_dir():
        raise StorageError(f"{folder}: {what} exists and is not a folder; give a folder")
    stamp_path = folder / FOLDER_STAMP
    owners: list[str] = []
    if stamp_path.is_file() and not stamp_path.is_symlink():
        try:
            obj = json.loads(stamp_path.read_text())
            owners = [str(c) for c in obj.get("commands", [])] if isinstance(obj, dict) else []
        except (OSError, ValueError):
            owners = []
    if folder.is_dir() and not ours & set(owners) and not force:
        names = [n for n in files if (folder / n).exists() or (folder / n).is_symlink()] if files is not None else \
            sorted(e.name for e in folder.iterdir() if e.name not in (FOLDER_STAMP, "logs"))
        foreign = [n for n in names if written_by(folder / n) not in ours]
        if foreign:
            shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
            raise StorageError(f"{folder}: {what} holds files {command!r} did not write ({shown}); "
                               "choose an empty or new folder, or pass --force to write there anyway")
    probe_writable(folder, what)
    if command not in owners:
        atomic_write_text(stamp_path, json.dumps({STAMP_KEY: command, "commands": owners + [command]}))
    return folder


def check_output(path: str | Path, command: str, inputs: Iterable[str | Path | None] = (), force: bool = False,
                 what: str = "--out", roots: Iterable[str | Path] = ()) -> Path:
    """Refuse a bad output location before any work (see the module docstring); returns the path.
    ``roots``: the dataset roots of the command's catalog (``dataset_roots``), never written into."""
    path = Path(path).expanduser()
    check_not_dataset(path, roots, what)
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


def temp_path(path: str | Path) -> Path:
    """A new, empty, uniquely named file beside ``path`` (``tempfile.mkstemp``: created with
    ``O_CREAT | O_EXCL``, so nothing planted at the name, a symlink included, is followed), for a
    writer that then renames it over ``path``. The folder is created if needed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(name, 0o644)  # mkstemp makes 0600; outputs are ordinary files
    return Path(name)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to a unique temporary file beside ``path`` and rename it over ``path``."""
    path = Path(path)
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        tmp = Path(name)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are ordinary files
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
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
