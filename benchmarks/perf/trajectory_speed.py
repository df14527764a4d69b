"""Trajectory estimation of `activelo data trajectories --method kiss-icp`: frames/s per actor and
the 1 -> 2 actor scaling, on a local Ray cluster.

Copies the scans of the KITTI slice (``../shared/data/kitti``, real HDL-64 scans, every sequence
00-10) into a pose-less pool (``--copies`` copies of each sequence, so there are enough tasks),
catalogs it and runs the job with 1 and then 2 concurrent tasks (one CPU each), a fresh estimate
each time (after an unreported warm-up run). Reports frames/s per actor (frames over the summed task time) and the wall-clock
speed-up of 2 actors over 1.

    OMP_NUM_THREADS=1 python benchmarks/perf/trajectory_speed.py [--copies 2]

Last line: one JSON object.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=2)
    ap.add_argument("--kitti", default=str(ROOT.parent / "shared" / "data" / "kitti"))
    args = ap.parse_args()

    from activelo_dist.config import load_config
    from activelo_dist.data.catalog import build_catalog, write_catalog
    from activelo_dist.pipeline.trajectories_job import estimate_trajectories

    seqs = sorted(p for p in Path(args.kitti).glob("sequences/*") if (p / "velodyne").is_dir())
    if not seqs:
        sys.exit(f"{args.kitti}: no KITTI sequences")
    tmp = Path(tempfile.mkdtemp(prefix="traj_speed_"))
    try:
        for c in range(args.copies):
            for s in seqs:
                shutil.copytree(s, tmp / "sequences" / f"{s.name}c{c}")
        cat = write_catalog(build_catalog(tmp), tmp / "catalog.parquet")
        cfg = load_config(None, [f"storage.root={tmp / 'run'}", "ray.num_cpus=2"])
        out: dict = {"sequences": len(seqs) * args.copies}
        for n in (2, 1, 2):  # the first run warms Ray Data and the workers up; not reported
            shutil.rmtree(tmp / "poses_est", ignore_errors=True)
            write_catalog(build_catalog(tmp), cat)
            res = estimate_trajectories(cfg, cat, "kiss-icp", concurrency=n)
            if res["n_failed"]:
                sys.exit(res["sequences"])
            out["frames"] = res["frames"]
            out[f"actors{n}_wall_s"] = round(res["wall_seconds"], 2)
            out[f"actors{n}_frames_per_s_per_actor"] = round(res["frames_per_s_per_actor"], 2)
        out["speedup_2_over_1"] = round(out["actors1_wall_s"] / out["actors2_wall_s"], 2)
        print(f"{out['frames']} frames: 1 actor {out['actors1_wall_s']} s, 2 actors {out['actors2_wall_s']} s "
              f"(x{out['speedup_2_over_1']}); {out['actors1_frames_per_s_per_actor']} frames/s per actor")
        harness.report(out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
