"""One writer per storage root: an exclusive ``fcntl.flock`` on ``<storage.root>/.activelo.lock``.

``hold_root(root, command)`` is taken by every command that writes run state (``activelo run``,
``jobs/active_loop.py`` through ``run_active_loop``, ``activelo train``) before any work. The
lock file holds a JSON record of its holder (pid, host, command, start time). A second process
gets ONE StorageError naming the holder. The lock is the open file: it goes when the process
ends, however it ends, so a record found under a free lock was left by a process that is gone;
it is taken over with a warning that says so. The lock is held until the process exits (or
``release_root``); taking it again in the same process is a no-op.
"""

from __future__ import annotations

import atexit
import fcntl
import json
import logging
import os
import socket
import time
from pathlib import Path

from activelo_dist.errors import StorageError

logger = logging.getLogger(__name__)

LOCK_NAME = ".activelo.lock"
_HELD: dict[str, int] = {}  # resolved root -> open descriptor of its lock file


def _describe(rec: dict) -> str:
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(rec.get("start", 0) or 0)))
    return f"pid {rec.get('pid', '?')} on {rec.get('host', '?')} ({rec.get('command', '?')}, since {since})"


def _read_record(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        raw = os.read(fd, 65536)
        rec = json.loads(raw.decode("utf-8")) if raw.strip() else {}
        return rec if isinstance(rec, dict) else {}
    except (OSError, ValueError):
        return {}


def hold_root(root: str | Path, command: str) -> Path:
    """Take the storage root's lock for this process (see the module docstring); its path."""
    root = Path(root).expanduser().resolve()
    key = str(root)
    path = root / LOCK_NAME
    if key in _HELD:
        return path
    try:
        root.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise StorageError(f"{path}: cannot open the storage root's lock file ({exc.strerror or exc})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        rec = _read_record(fd)
        os.close(fd)
        raise StorageError(f"{root}: storage root in use by another activelo process, {_describe(rec)}; "
                           f"wait for it to finish or stop it (one writer per storage root; lock {path})") from None
    except OSError as exc:
        os.close(fd)
        raise StorageError(f"{path}: cannot lock the storage root ({exc.strerror or exc})") from None
    old = _read_record(fd)
    if old:
        logger.warning("%s: took over the lock left by %s, which is no longer running", root, _describe(old))
    rec = {"pid": os.getpid(), "host": socket.gethostname(), "command": command, "start": time.time()}
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(rec).encode(), 0)
    os.fsync(fd)
    if not _HELD:
        atexit.register(_release_all)  # a normal end (or Ctrl-C) leaves no record behind
    _HELD[key] = fd
    return path


def _release_all() -> None:
    for key in list(_HELD):
        release_root(key)


def release_root(root: str | Path) -> None:
    """Give the lock back (the record is cleared, so the next holder finds none)."""
    key = str(Path(root).expanduser().resolve())
    fd = _HELD.pop(key, None)
    if fd is None:
        return
    try:
        os.ftruncate(fd, 0)
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
