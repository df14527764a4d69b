"""Generate some of the benchmark preset's sequences (seed 0) and write their catalog.

    python benchmarks/synth_subset.py OUT test              # the test split (18 sequences)
    python benchmarks/synth_subset.py OUT test val          # the test and val splits
    python benchmarks/synth_subset.py OUT test_s2_1 kitti01 # named ones

KITTI poses are looked up at /work/shared/data/kitti/poses unless KITTI_POSES is set. The last
line is one JSON object per split: sequences, scans, generation wall seconds (one core, in
process), bytes on disk, length range (m) and the KITTI segments (100-800 m, every 10th frame)
each sequence gives.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from activelo_dist.core.metrics import KITTI_LENGTHS_M, segment_errors
from activelo_dist.data.catalog import make_catalog, write_catalog
from activelo_dist.data.kitti import load_poses_file
from activelo_dist.data.synth.generate import generate_sequence
from activelo_dist.data.synth.presets import PRESET_VERSIONS, build_preset

SPLITS = ("pool", "test", "val")


def main() -> None:
    out, want = Path(sys.argv[1]), sys.argv[2:]
    specs = build_preset("benchmark", 0, os.environ.get("KITTI_POSES", "/work/shared/data/kitti/poses"))
    splits = [w for w in want if w in SPLITS]
    sel = [s for s in specs if s.split in splits or s.sequence_id in want]
    rows, stats = [], []
    for s in sel:
        t0 = time.time()
        r = generate_sequence(s, out, nthreads=1)
        wall = time.time() - t0
        rows.append(r)
        poses = load_poses_file(out / "poses" / f"{s.sequence_id}.txt")
        n_seg = len(segment_errors(poses, poses, KITTI_LENGTHS_M, 10))
        size = int(subprocess.check_output(["du", "-sb", str(out / "sequences" / s.sequence_id)]).split()[0])
        stats.append({"split": s.split, "group": s.group, "n_scans": int(r["n_scans"]), "length_m": float(r["length_m"]),
                      "wall_s": wall, "bytes": size, "segments": n_seg})
        print(s.sequence_id, s.scene.scene_type, s.weather.rate, f"{wall:.1f}s", f"{r['length_m']:.0f} m",
              f"{n_seg} segments", flush=True)
    write_catalog(make_catalog(rows), out / "catalog.parquet")
    summary: dict = {"preset": "benchmark", "preset_version": PRESET_VERSIONS["benchmark"]}
    for sp in sorted({x["split"] for x in stats}):
        xs = [x for x in stats if x["split"] == sp]
        summary[sp] = {"sequences": len(xs), "scans": sum(x["n_scans"] for x in xs),
                       "wall_s": round(sum(x["wall_s"] for x in xs), 1), "bytes": sum(x["bytes"] for x in xs),
                       "length_m_min": round(min(x["length_m"] for x in xs)),
                       "length_m_max": round(max(x["length_m"] for x in xs)),
                       "segments_min": min(x["segments"] for x in xs),
                       "segments_median": float(np.median([x["segments"] for x in xs])),
                       "per_group": {g: len([x for x in xs if x["group"] == g]) for g in sorted({x["group"] for x in xs})}}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
