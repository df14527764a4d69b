"""benchmarks/ as a set: every script indexed in benchmarks/README.md and ending with the shared
harness's JSON line, and no test importing a benchmark script."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCH = REPO / "benchmarks"
SCRIPTS = sorted([*(BENCH / "perf").glob("*.py"), *(BENCH / "science").glob("*.py")])
NOT_YET_ON_THE_HARNESS: set[str] = set()  # scripts still at the top level of benchmarks/


def test_every_benchmark_script_is_indexed_and_reports_through_the_harness():
    index = (BENCH / "README.md").read_text()
    assert len(SCRIPTS) >= 15
    for path in SCRIPTS:
        rel = path.relative_to(BENCH).as_posix()
        assert f"`{rel}`" in index, f"{rel} is not in benchmarks/README.md"
        src = path.read_text()
        assert "harness.report(" in src and "import harness" in src, f"{rel} does not end with harness.report"
    for path in BENCH.glob("*.py"):  # scripts still at the top level are indexed too
        if path.name != "harness.py":
            assert f"`{path.name}`" in index and path.name in NOT_YET_ON_THE_HARNESS, path.name


def test_no_test_imports_a_benchmark_script():
    for path in sorted((REPO / "tests").glob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith("benchmarks"), f"{path.name}:{node.lineno}"
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith("benchmarks") for a in node.names), f"{path.name}:{node.lineno}"


def test_the_harness_prints_the_figures_and_the_run_stamp_last(tmp_path):
    """A script the way benchmarks/ writes them (harness appended to sys.path, report at the end),
    in its own process: its figures and the stamp are the last stdout line."""
    script = tmp_path / "bench.py"
    script.write_text(
        "import sys\n"
        f"sys.path.append({str(BENCH)!r})\n"
        "import harness\n"
        "print('a readable line first')\n"
        "total = sum(i * i for i in range(2_000_000))  # some CPU to measure\n"
        "blob = bytearray(64 * 2**20)  # 64 MB resident\n"
        "harness.report({'sum': total, 'blob_mb': len(blob) // 2**20})\n")
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, str(script), "--flag"], capture_output=True, text=True, timeout=300,
                          cwd=REPO, env=env)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert lines[0] == "a readable line first"
    res = json.loads(lines[-1])
    assert res["sum"] == sum(i * i for i in range(2_000_000)) and res["blob_mb"] == 64
    run = res["run"]
    assert run["wall_s"] > 0 and run["cpu_s"] > 0 and run["peak_rss_mb"] >= 64
    assert run["package"] == str(REPO / "activelo_dist")  # the checkout PYTHONPATH names
    head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, cwd=REPO).stdout
    assert head.strip() in run["commit"]  # the checkout's commit ("unknown" only without git)
    assert run["machine"]["cpus"] == os.cpu_count() and run["argv"] == [str(script), "--flag"]
