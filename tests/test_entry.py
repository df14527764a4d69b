"""The entry layer both surfaces share (``pipeline/entry.py``): default sequences and run names,
one-line errors, and a job and a command printing the same line for the same failure."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from activelo_dist.data.catalog import make_catalog, write_catalog
from activelo_dist.errors import ConfigError, DataError
from activelo_dist.pipeline.entry import error_line, parse_ids, training_ids, training_run_name

REPO = Path(__file__).resolve().parents[1]


def _catalog(tmp_path: Path) -> Path:
    rows = [{"sequence_id": s, "root": str(tmp_path), "n_frames": 3, "n_scans": 3, "length_m": 2.0, "split": split}
            for s, split in (("a", "pool"), ("b", "pool"), ("t", "test"))]
    path = tmp_path / "catalog.parquet"
    write_catalog(make_catalog(rows), path)
    return path


def test_training_ids_default_to_the_pool_and_names_resume(tmp_path):
    cat = _catalog(tmp_path)
    assert parse_ids(" a, b,,c ") == ["a", "b", "c"] and parse_ids("") == []
    assert training_ids(cat) == ["a", "b"]  # the test split is never trained on by default
    assert training_ids(cat, "t") == ["t"] and training_ids(cat, ["b"]) == ["b"]
    n1 = training_run_name(["b", "a"], None, 3)
    assert n1 == training_run_name(["a", "b"], None, 3) and n1.endswith("-e3")  # order-free: resumes
    assert training_run_name(["a"], None, 3) != n1
    with pytest.raises(ConfigError, match="--epochs must be >= 1"):
        training_run_name(["a"], None, 0)
    empty = tmp_path / "e"
    empty.mkdir()
    rows = [{"sequence_id": "t", "root": str(tmp_path), "n_frames": 3, "n_scans": 3, "length_m": 2.0, "split": "test"}]
    write_catalog(make_catalog(rows), empty / "catalog.parquet")
    with pytest.raises(ConfigError, match="no sequences to train on"):
        training_ids(empty / "catalog.parquet")


def test_error_line_names_the_file_and_leaves_bugs_alone(tmp_path):
    assert error_line(DataError("x.parquet: bad")) == "error: x.parquet: bad"
    try:
        open(tmp_path)  # a directory where a file was expected
    except OSError as exc:
        line = error_line(exc)
    assert line is not None and line.startswith(f"error: {tmp_path}: ") and "Errno" not in line
    assert "not UTF-8" in (error_line(UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte")) or "")
    assert error_line(KeyError("bug")) is None


def test_a_job_and_a_command_print_the_same_error_line(tmp_path):
    """jobs/score.py and `activelo` share the entry layer: a bad run state is one line, exit 1."""
    cat = _catalog(tmp_path)
    state = tmp_path / "state.json"
    state.write_text(json.dumps({"selected": "nope"}))
    r = subprocess.run([sys.executable, str(REPO / "jobs" / "score.py"), "--checkpoint", str(tmp_path / "ck"),
                        "--catalog", str(cat), "--state", str(state), "--out", str(tmp_path / "s.parquet"),
                        "--set", f"storage.root={tmp_path / 'root'}", "--set", "tracking.enabled=false"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: {state}: not a readable run state"), r.stderr
