"""A quiet console: one live progress line on the terminal, everything else in a log file.

``QuietConsole(log_path, verbose)`` is a context manager for the long commands (``run``, ``itss``,
``train``, ``evaluate``, ``baseline``, ``data synth``). Inside it

- file descriptors 1 and 2 point at ``log_path``: Ray's worker logs and progress bars, the Train
  controller's messages, library INFO logs, warnings of third-party code, and the child processes
  Ray starts (they inherit the descriptors) all land there;
- the terminal keeps WARNING and ERROR log lines of this package and the progress line
  (``status(text)``): rewritten in place on a TTY, one line per phase change otherwise (a pipe);
- ``echo(text)`` prints a result line on the real stdout.

``verbose=True`` changes nothing: everything goes to the terminal as before, with INFO logs.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path

from activelo_dist.redact import RedactingFormatter, redact

FORMAT = "%(levelname)s %(name)s: %(message)s"


def fmt_duration(seconds: float) -> str:
    s = int(max(0, seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class QuietConsole:
    def __init__(self, log_path: str | Path | None, verbose: bool = False):
        self.log_path = Path(log_path) if log_path is not None else None
        self.verbose = verbose or self.log_path is None
        self.t0 = time.time()
        self._last_key: object = None
        self._line_open = False
        self.initial_status: str = ""  # progress line shown on entering (set by cli.common.quiet)
        self.term = sys.stderr
        self.out = sys.stdout

    # -- context ---------------------------------------------------------------------------
    def __enter__(self) -> QuietConsole:
        root = logging.getLogger()
        self._saved_handlers = list(root.handlers)
        self._saved_level = root.level
        if self.verbose:
            return self
        assert self.log_path is not None  # verbose is forced on when there is no log path
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "a", buffering=1, encoding="utf-8", errors="replace")  # noqa: SIM115
        self._log.write(f"\n==== {time.strftime('%Y-%m-%d %H:%M:%S')} {redact(' '.join(sys.argv))}\n")
        sys.stdout.flush()
        sys.stderr.flush()
        self._saved_fds = (os.dup(1), os.dup(2))
        self.out = os.fdopen(os.dup(self._saved_fds[0]), "w", buffering=1, encoding="utf-8", errors="replace")
        self.term = os.fdopen(os.dup(self._saved_fds[1]), "w", buffering=1, encoding="utf-8", errors="replace")
        self._tty = self.term.isatty()
        os.dup2(self._log.fileno(), 1)
        os.dup2(self._log.fileno(), 2)
        file_h = logging.StreamHandler(self._log)
        file_h.setFormatter(RedactingFormatter("%(asctime)s " + FORMAT))
        file_h.setLevel(logging.INFO)
        term_h = logging.StreamHandler(self)  # write() below keeps the progress line intact
        term_h.setFormatter(RedactingFormatter(FORMAT))
        term_h.setLevel(logging.WARNING)
        term_h.addFilter(lambda r: r.name.startswith("activelo_dist"))
        root.handlers = [file_h, term_h]
        root.setLevel(logging.INFO)
        if self.initial_status:
            self.status(self.initial_status, "initial")
        return self

    def __exit__(self, *exc) -> None:
        if not self.verbose:
            self._shutdown_ray()
        self.clear_status()
        root = logging.getLogger()
        root.handlers = self._saved_handlers
        root.setLevel(self._saved_level)
        if self.verbose:
            return
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self._saved_fds[0], 1)
        os.dup2(self._saved_fds[1], 2)
        for fd in self._saved_fds:
            os.close(fd)
        self.out.flush()
        self.term.flush()
        self._log.close()

    @staticmethod
    def _shutdown_ray() -> None:
        """Ray's log threads would print to the terminal once it is restored: stop Ray inside."""
        ray = sys.modules.get("ray")
        if ray is not None and getattr(ray, "is_initialized", lambda: False)():
            try:
                ray.shutdown()
            except Exception:  # noqa: BLE001  shutting down is best effort
                pass

    # -- output ----------------------------------------------------------------------------
    def write(self, text: str) -> int:  # the terminal log handler's stream
        self.clear_status()
        self.term.write(text)
        return len(text)

    def flush(self) -> None:
        self.term.flush()

    def echo(self, text: str = "") -> None:
        self.clear_status()
        self.out.write(text + "\n")
        self.out.flush()

    def elapsed(self) -> float:
        return time.time() - self.t0

    def status(self, text: str, key: object = None) -> None:
        """The progress line: in place on a TTY; on a pipe only when ``key`` (the phase) changes."""
        if self.verbose or not text:
            return
        line = f"{text}  [{fmt_duration(self.elapsed())}]"
        if getattr(self, "_tty", False):
            width = 200
            try:
                width = os.get_terminal_size(self.term.fileno()).columns - 1
            except OSError:
                pass
            self.term.write("\r\x1b[K" + line[:width])
            self.term.flush()
            self._line_open = True
        elif key != self._last_key:
            self._last_key = key
            self.term.write(line + "\n")
            self.term.flush()

    def clear_status(self) -> None:
        if self._line_open:
            self.term.write("\r\x1b[K")
            self.term.flush()
            self._line_open = False


class RunDisplay:
    """The progress line of ``activelo run``: strategy × seed, round k/N, phase, epoch and loss, ETA."""

    def __init__(self, console: QuietConsole, progress_path: Path):
        self.console = console
        self.path = Path(progress_path)
        self.started = time.time()

    def text(self) -> tuple[str, object]:
        from activelo_dist.pipeline.progress import read_progress, train_epoch

        p = read_progress(self.path)
        if not p or p.get("t", 0) < self.started - 1:  # nothing yet, or a previous job's file
            return "starting Ray", ("start",)
        phase = p.get("phase", "")
        if phase == "pool":
            return "pool: generate (if absent) and check the sequences", ("pool",)
        if phase == "done":
            return "done: writing the summary", ("done",)
        if str(p.get("run", "")).startswith("baseline-"):  # classical rows, before the runs
            return f"{p['run']}: {p.get('detail', '')} on the test split", (p.get("run"), "baseline")
        parts = [f"{p.get('run', '')} ({p.get('run_index', 0)}/{p.get('n_runs', 0)})"]
        n_rounds = int(p.get("n_rounds") or 0)
        parts.append(f"round {p.get('round', 0)}/{n_rounds}" if n_rounds else "full pool")
        detail = phase
        if phase == "train":
            e0, e1 = int(p.get("epoch_from") or 0), int(p.get("epoch_to") or 0)
            got = train_epoch(p["train_dir"]) if p.get("train_dir") else None
            done = (got[0] - e0) if got and got[0] > e0 else 0
            detail = f"train epoch {min(done + 1, e1 - e0)}/{e1 - e0}"
            if got and done:
                detail += f" (loss {got[1]:.3f})"
        elif p.get("detail"):
            detail = f"{phase} {p['detail']}"
        parts.append(detail)
        total, done_steps = int(p.get("steps_total") or 0), int(p.get("steps_done") or 0)
        if total:
            pct = 100.0 * done_steps / total
            eta = ""
            if done_steps:
                eta = f", ETA {fmt_duration(self.console.elapsed() * (total - done_steps) / done_steps)}"
            parts.append(f"{pct:.0f}%{eta}")
        return " · ".join(parts), (p.get("run"), p.get("round"), phase)

    def tick(self) -> None:
        text, key = self.text()
        self.console.status(text, key)
