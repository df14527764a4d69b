"""The whole loop on an unlabelled pool imported from bags: `data import` (pool without poses,
test split with a pose topic) → `data trajectories --method kiss-icp` → `activelo run`."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_helpers import odometry, pointcloud2, typestore_for, write_bag

from activelo_dist.data.catalog import read_catalog
from activelo_dist.data.kitti import KittiSequence
from tests.helpers import TINY_LOOP_CONFIG

pytestmark = [pytest.mark.slow, pytest.mark.ray]
T0 = 1_700_000_000_000_000_000


def _cli(*args, timeout=900):
    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "ACTIVELO_MLFLOW_URI")}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    return subprocess.run([sys.executable, "-m", "activelo_dist", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def _bags(tiny_pool: Path, out: Path) -> dict[str, list[Path]]:
    """Each tiny sequence as a plain .mcap: its scans on /points, the test ones with /odom."""
    ts = typestore_for("mcapfile")
    cat = read_catalog(tiny_pool).to_pylist()
    groups: dict[str, list[Path]] = {}
    for r in cat:
        seq = KittiSequence(r["root"], r["sequence_id"])
        stamps = [T0 + int(round(t * 1e9)) for t in seq.times[seq.scan_frames]]
        topics = {"/points": [(t, pointcloud2(ts, seq.load_scan(int(f)), t), "sensor_msgs/msg/PointCloud2")
                              for t, f in zip(stamps, seq.scan_frames, strict=True)]}
        if r["split"] == "test":
            topics["/odom"] = [(t, odometry(ts, seq.poses[int(f)], t), "nav_msgs/msg/Odometry")
                               for t, f in zip(stamps, seq.scan_frames, strict=True)]
        key = f"{r['split']}:{r['domain']}:{r['weather']}"
        groups.setdefault(key, []).append(write_bag(out / r["sequence_id"], "mcapfile", topics))
    return groups


def test_run_on_a_poseless_imported_pool(tiny_pool, tmp_path):
    groups = _bags(tiny_pool, tmp_path)
    root = tmp_path / "drives"
    for key, bags in groups.items():
        split, domain, weather = key.split(":")
        extra = ["--pose-topic", "/odom"] if split == "test" else []
        r = _cli("data", "import", *bags, "--out", root, "--split", split, "--domain", domain, "--weather", weather,
                 *extra)
        assert r.returncode == 0, r.stderr[-3000:]
        assert sum("scans ->" in ln for ln in r.stdout.splitlines()) == len(bags)  # one line per source
    cat = root / "catalog.parquet"
    t = read_catalog(cat)
    src = dict(zip(t.column("sequence_id").to_pylist(), t.column("pose_source").to_pylist(), strict=True))
    assert {s for k, s in src.items() if k.startswith("test")} == {"topic"}
    assert {s for k, s in src.items() if not k.startswith("test")} == {"none"}
    assert not any((root / "poses" / f"{k}.txt").exists() for k in src if not k.startswith("test"))

    r = _cli("data", "trajectories", cat, "--method", "kiss-icp")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "5 trajectories estimated (kiss-icp), 0 failed, 3 with poses already" in r.stdout
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(TINY_LOOP_CONFIG.replace("{experiment}", "poseless").format(root=tmp_path / "root", catalog=cat))
    r = _cli("run", "--config", cfg)
    assert r.returncode == 0, r.stderr[-3000:]
    run_dir = tmp_path / "root" / "runs" / "poseless" / "activelo-s0"
    st = json.loads((run_dir / "state.json").read_text())
    assert st["finished"] and [s["reason"] for s in st["selected"][:2]] == ["itss", "itss"]
    itss = json.loads((tmp_path / "root" / "itss" / "selection.json").read_text())
    assert itss["trajectory_sources"] == {"estimated:kiss-icp": 2}  # ITSS of the general pool: both estimated
    assert [x["trajectory_source"] for x in itss["sequences"]] == ["estimated:kiss-icp"] * 2
    ev = json.loads((run_dir / "eval_round01" / "evaluation.json").read_text())
    assert sorted(ev["sequences"]) == ["test_dyn0", "test_s1_0", "test_s2_0"]  # the test split, against its poses
    assert all(not s["error"] and np.isfinite(s["rpe_t"]) for s in ev["sequences"].values())
