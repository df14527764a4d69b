"""Seconds per scan of each classical baseline (1 thread), and its per-pair error, on real KITTI.

    python benchmarks/perf/baselines_speed.py [--kitti ../shared/data/kitti] [--sequences 01 02 ...]

Registers the scans of each sequence in order (as `activelo baseline` does) and prints one line
per method: scans, wall seconds, seconds per scan, mean per-pair error (m, deg); the last line is
one JSON object of the same figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402
import numpy as np  # noqa: E402

from activelo_dist.config import BaselinesConfig  # noqa: E402
from activelo_dist.core.metrics import pair_errors  # noqa: E402
from activelo_dist.data.baselines import BASELINES, baseline_params, get_baseline  # noqa: E402
from activelo_dist.data.kitti import KittiSequence  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kitti", default=str(Path(__file__).resolve().parents[3] / "shared/data/kitti"))
    ap.add_argument("--sequences", nargs="*", default=[f"{i:02d}" for i in range(1, 11)])
    ap.add_argument("--methods", nargs="*", default=sorted(BASELINES))
    args = ap.parse_args()
    seqs = [KittiSequence(args.kitti, s) for s in args.sequences]
    scans = {s.sequence_id: [p for _, p in s.iter_scans()] for s in seqs}  # read once, outside the timing
    ev = BaselinesConfig()
    res: dict = {}
    print(f"{'method':<10} {'scans':>6} {'wall_s':>8} {'s/scan':>8} {'RPE_t[m]':>9} {'RPE_r[deg]':>10}")
    for method in args.methods:
        n, wall, et, er = 0, 0.0, [], []
        for s in seqs:
            odom = get_baseline(method, baseline_params(method, ev))
            t0 = time.perf_counter()
            T = odom.run(scans[s.sequence_id])
            wall += time.perf_counter() - t0
            n += len(T)
            pt, pr = pair_errors(s.poses[s.scan_frames], T)
            et.extend(pt)
            er.extend(pr)
        print(f"{method:<10} {n:>6d} {wall:>8.2f} {wall / n:>8.3f} {np.mean(et):>9.4f} {np.mean(er):>10.4f}")
        res[method] = {"scans": n, "wall_s": round(wall, 3), "s_per_scan": round(wall / n, 4),
                       "rpe_t_m": round(float(np.mean(et)), 4), "rpe_r_deg": round(float(np.mean(er)), 4)}
    harness.report(res)


if __name__ == "__main__":
    main()
