import subprocess
import sys
import time

import pytest

from activelo_dist.data.catalog import make_catalog, write_catalog


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "activelo_dist", *args], capture_output=True, text=True, timeout=timeout)


def test_help_is_fast_and_lists_commands():
    t = time.perf_counter()
    r = run("--help")
    elapsed = time.perf_counter() - t
    assert r.returncode == 0, r.stderr
    assert "data" in r.stdout
    assert elapsed < 2.0, f"activelo --help took {elapsed:.2f} s"
    # the CLI module must not pull heavy libraries at import
    code = "import sys, activelo_dist.cli; print([m for m in ('ray','torch','open3d','mlflow') if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip()
    assert out == "[]"


def test_catalog_and_inspect_real_kitti(kitti_root, tmp_path):
    out = tmp_path / "k.parquet"
    r = run("data", "catalog", str(kitti_root), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "11 sequences" in r.stdout
    r = run("data", "inspect", str(out))
    assert r.returncode == 0, r.stderr
    for sid, n in [("00", 4541), ("04", 271), ("10", 1201)]:
        assert any(line.split()[:1] == [sid] and str(n) in line.split() for line in r.stdout.splitlines())


def test_known_errors_are_one_line_exit_1(tmp_path):
    r = run("data", "inspect", str(tmp_path / "missing.parquet"))
    assert r.returncode == 1
    assert r.stderr.strip().startswith("error:") and "missing.parquet" in r.stderr
    assert "Traceback" not in r.stderr
    rows = [dict(sequence_id="a", root="/r", n_frames=3, n_scans=3, length_m=2.0)]
    write_catalog(make_catalog(rows), tmp_path / "c.parquet")
    assert run("data", "inspect", str(tmp_path / "c.parquet")).returncode == 0


@pytest.mark.parametrize("cmd", [["data", "catalog", "--help"], ["data", "inspect", "--help"]])
def test_subcommand_help(cmd):
    assert run(*cmd).returncode == 0
