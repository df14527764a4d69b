"""A quiet console: one live progress line on the terminal (rich), everything else in a log file.

``QuietConsole(log_path, verbose)`` is a context manager for the long commands (``run``, ``itss``,
``train``, ``evaluate``, ``baseline``, ``data synth``). Inside it

- file descriptors 1 and 2 point at ``log_path``: Ray's worker logs, the Train controller's
  messages, library INFO logs, warnings of third-party code, and the child processes Ray starts
  (they inherit the descriptors) all land there;
- the terminal keeps WARNING and ERROR log lines of this package and the progress line
  (``status(text)``): a rich live display on a TTY (redrawn in place, its clock ticking), one plain
  line per phase change otherwise (a pipe: no escape codes);
- ``echo(text)`` prints a result line on the real stdout.

The progress comes in one shape, a dict of the fields ``pipeline/progress.py`` describes:
``RunDisplay`` reads it from the driver's ``progress.json`` (``activelo run``), ``feed()`` takes it
straight from work done in this process (``activelo data synth``); ``progress_text`` renders both.

``verbose=True`` changes nothing: everything goes to the terminal as before, with INFO logs.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from activelo_dist.redact import RedactingFormatter, redact

if TYPE_CHECKING:
    from rich.live import Live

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
        self._line = ""
        self._live: Live | None = None  # rich.live.Live while the progress line is shown on a TTY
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
        if self._live is not None:  # rich prints it above the live line
            from rich.text import Text

            self._live.console.print(Text(text.rstrip("\n")), soft_wrap=True)
        else:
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

    def _render(self):
        from rich.text import Text

        return Text(f"{self._line}  [{fmt_duration(self.elapsed())}]", no_wrap=True, overflow="ellipsis")

    def status(self, text: str, key: object = None) -> None:
        """The progress line: live on a TTY; on a pipe a plain line only when ``key`` (the phase) changes."""
        if self.verbose or not text:
            return
        self._line = text
        if getattr(self, "_tty", False):
            if self._live is None:
                from rich.console import Console
                from rich.live import Live

                live = Live(console=Console(file=self.term), get_renderable=self._render, transient=True,
                            refresh_per_second=2, redirect_stdout=False, redirect_stderr=False)
                live.start()
                self._live = live
            self._live.refresh()
        elif key != self._last_key:
            self._last_key = key
            self.term.write(f"{text}  [{fmt_duration(self.elapsed())}]\n")
            self.term.flush()

    def clear_status(self) -> None:
        if self._live is not None:
            self._live.stop()  # transient: the line is erased
            self._live = None

    def feed(self) -> Feed:
        """A progress sink (``update(**fields)``) for work done in this process, shown as the progress line."""
        return Feed(self)


class Feed:
    """``update(**fields)`` like ``pipeline.progress.ProgressWriter``, rendered at once instead of written."""

    def __init__(self, console: QuietConsole):
        self.console = console
        self.state: dict = {}

    def update(self, **fields) -> None:
        self.state.update(fields)
        text, key = progress_text(self.state, self.console.elapsed())
        self.console.status(text, key)


def _percent(done: int, total: int, elapsed: float) -> str:
    eta = f", ETA {fmt_duration(elapsed * (total - done) / done)}" if done else ""
    return f"{100.0 * done / total:.0f}%{eta}"


def progress_text(p: dict, elapsed: float) -> tuple[str, object]:
    """The progress line of one progress dict, and its phase key (a pipe gets a line per key)."""
    from activelo_dist.pipeline.progress import train_epoch

    phase = p.get("phase", "")
    if phase == "synth":  # one pool generated: a line per tenth on a pipe
        done, total = int(p.get("seq_done") or 0), int(p.get("seq_total") or 0)
        last = f" (last {p['detail']})" if p.get("detail") else ""
        if not total:
            return f"synth '{p.get('preset', '')}': checking the sequences on disk", ("synth",)
        return (f"synth '{p.get('preset', '')}': {done}/{total} sequences{last} · {_percent(done, total, elapsed)}",
                ("synth", 10 * done // total))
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
        parts.append(_percent(done_steps, total, elapsed))
    return " · ".join(parts), (p.get("run"), p.get("round"), phase)


class RunDisplay:
    """The progress line of ``activelo run``: strategy × seed, round k/N, phase, epoch and loss, ETA,
    read from the driver actor's ``progress.json``."""

    def __init__(self, console: QuietConsole, progress_path: Path):
        self.console = console
        self.path = Path(progress_path)
        self.started = time.time()

    def text(self) -> tuple[str, object]:
        from activelo_dist.pipeline.progress import read_progress

        p = read_progress(self.path)
        if not p or p.get("t", 0) < self.started - 1:  # nothing yet, or a previous job's file
            return "starting Ray", ("start",)
        return progress_text(p, self.console.elapsed())

    def tick(self) -> None:
        text, key = self.text()
        self.console.status(text, key)
