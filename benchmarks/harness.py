"""What every benchmark script reports besides its own figures: wall, CPU, peak RSS, the commit and
the machine, on the JSON last line.

A script imports this module near its top (the clock starts at the import) and ends with
``report(figures)`` instead of ``print(json.dumps(figures))``::

    sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/
    import harness  # noqa: E402
    ...
    harness.report({"pairs_per_s": 22.1, ...})

The last stdout line is then one JSON object: the script's figures, plus ``"run"``:

- ``wall_s``: since the import of this module;
- ``cpu_s``: user + system CPU of this process and of its children that have exited (Ray's
  workers count once ``ray.shutdown()`` has reaped them; a script that keeps Ray up reports its
  own process only, and ``cpu_children_s`` says how much came from children);
- ``peak_rss_mb``: this process's peak resident set; ``children_peak_rss_mb``: the largest of its
  exited children's;
- ``commit``: ``git describe --always --dirty`` of the checkout holding the imported
  ``activelo_dist`` (so ``PYTHONPATH=<other checkout>`` runs are told apart), and that path;
- ``machine``: host name, CPU model and count, memory, Python, the 1-minute load average at the
  start and at the end (a shared machine shows here), and the UTC time of the report;
- ``argv``: the command line.

Appending (not inserting) ``benchmarks/`` to ``sys.path`` leaves ``PYTHONPATH`` in charge of which
checkout of the package is measured.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

_T0 = time.perf_counter()
_LOAD0 = os.getloadavg()[0]


def _cpu() -> tuple[float, float]:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime, kids.ru_utime + kids.ru_stime


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _mem_gib() -> float | None:
    try:
        return round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        return None


def commit() -> dict:
    """The commit of the checkout whose ``activelo_dist`` this process imports (or would import)."""
    try:
        import activelo_dist

        pkg = Path(activelo_dist.__file__).resolve().parent
    except ImportError:
        pkg = Path(__file__).resolve().parents[1] / "activelo_dist"
    try:
        desc = subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=12"], cwd=pkg.parent,
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        desc = ""
    return {"commit": desc or "unknown", "package": str(pkg)}


def machine() -> dict:
    return {"host": platform.node(), "cpu": _cpu_model(), "cpus": os.cpu_count(), "mem_gib": _mem_gib(),
            "python": platform.python_version(), "loadavg_1min_start": round(_LOAD0, 2),
            "loadavg_1min_end": round(os.getloadavg()[0], 2),
            "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def measures() -> dict:
    own, kids = _cpu()
    return {"wall_s": round(time.perf_counter() - _T0, 3), "cpu_s": round(own + kids, 3),
            "cpu_children_s": round(kids, 3),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
            "children_peak_rss_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1)}


def report(figures: dict) -> dict:
    """Print ``figures`` plus the ``run`` stamp as one JSON object on one line (the last line); returns it."""
    out = {**figures, "run": {**measures(), **commit(), "machine": machine(), "argv": sys.argv}}
    sys.stdout.flush()
    print(json.dumps(out, default=str), flush=True)
    return out
