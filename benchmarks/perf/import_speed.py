"""Import throughput of `activelo data import`, in scans/s on one core, for a ROS 2 MCAP bag and a
folder of binary PCD files.

Writes ``--scans`` real KITTI scans (``../shared/data/kitti``, ~120k points each, repeated in
order) as a ROS 2 bag with MCAP storage (rosbags' writer, Velodyne-style PointCloud2 layout, 32
bytes a point) and as a folder of binary PCD files with an extra ``ring`` field (pypcd4), then
imports each ``--repeats`` times in this process (one core: ``OMP_NUM_THREADS=1``) into a fresh
output folder and reports the median scans/s. The parse and the .bin write are the work; a Ray
task per source adds no per-scan cost, so a cluster imports ``n_cores x`` this rate over many
sources.

    OMP_NUM_THREADS=1 python benchmarks/perf/import_speed.py [--scans 60] [--repeats 3]

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--kitti", default=str(ROOT.parent / "shared" / "data" / "kitti"))
    args = ap.parse_args()

    from bag_helpers import pointcloud2, typestore_for, write_bag
    from pypcd4 import Encoding, PointCloud

    from activelo_dist.data.importer import import_source
    from activelo_dist.data.kitti import read_scan

    files = sorted(Path(args.kitti).glob("sequences/*/velodyne/*.bin"))
    if not files:
        sys.exit(f"{args.kitti}: no KITTI scans")
    scans = [read_scan(f) for f in files[: min(len(files), args.scans)]]
    tmp = Path(tempfile.mkdtemp(prefix="import_speed_"))
    try:
        ts = typestore_for("mcap")
        t0 = 1_700_000_000_000_000_000
        msgs = [(t0 + k * 100_000_000, pointcloud2(ts, scans[k % len(scans)], t0 + k * 100_000_000),
                 "sensor_msgs/msg/PointCloud2") for k in range(args.scans)]
        bag = write_bag(tmp / "drive_mcap", "mcap", {"/points": msgs})
        del msgs
        pcd = tmp / "drive_pcd"
        pcd.mkdir()
        for k in range(args.scans):
            s = scans[k % len(scans)]
            ring = (np.arange(len(s)) % 64).astype(np.uint16)
            PointCloud.from_points([s[:, 0], s[:, 1], s[:, 2], s[:, 3], ring], ("x", "y", "z", "intensity", "ring"),
                                   (np.float32,) * 4 + (np.uint16,)).save(pcd / f"{k:06d}.pcd", encoding=Encoding.BINARY)
        points = float(np.mean([len(scans[k % len(scans)]) for k in range(args.scans)]))
        out: dict = {"scans": args.scans, "points_per_scan": round(points), "repeats": args.repeats}
        for name, src in (("ros2_mcap", bag), ("pcd_binary", pcd)):
            rates = []
            for r in range(args.repeats):
                dest = tmp / f"out_{name}_{r}"
                t = time.perf_counter()
                s = import_source(src, dest)
                dt = time.perf_counter() - t
                if s.status != "imported":
                    sys.exit(s.line())
                rates.append(args.scans / dt)
                shutil.rmtree(dest)
            out[f"{name}_scans_per_s_per_core"] = round(statistics.median(rates), 1)
            out[f"{name}_mpoints_per_s_per_core"] = round(statistics.median(rates) * points / 1e6, 2)
        print(f"ROS 2 MCAP: {out['ros2_mcap_scans_per_s_per_core']} scans/s; PCD: {out['pcd_binary_scans_per_s_per_core']} "
              f"scans/s (one core, {out['points_per_scan']} points a scan)")
        harness.report(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
