"""Generate some of the benchmark preset's sequences (seed 0) and write their catalog.

    python benchmarks/synth_subset.py OUT test              # the 19 test sequences
    python benchmarks/synth_subset.py OUT test_s2_1 kitti01 # named ones

KITTI poses are looked up at /work/shared/data/kitti/poses unless KITTI_POSES is set.
"""

import os
import sys
import time
from pathlib import Path

from activelo_dist.data.catalog import make_catalog, write_catalog
from activelo_dist.data.synth.generate import generate_sequence
from activelo_dist.data.synth.presets import build_preset


def main() -> None:
    out, want = Path(sys.argv[1]), sys.argv[2:]
    specs = build_preset("benchmark", 0, os.environ.get("KITTI_POSES", "/work/shared/data/kitti/poses"))
    sel = [s for s in specs if (s.split == "test" if want == ["test"] else s.sequence_id in want)]
    rows = []
    for s in sel:
        t0 = time.time()
        r = generate_sequence(s, out, nthreads=1)
        rows.append(r)
        print(s.sequence_id, s.scene.scene_type, s.weather.rate, f"{time.time() - t0:.1f}s",
              {k: r[k] for k in ("n_scans", "scan_length_m", "mean_points") if k in r}, flush=True)
    write_catalog(make_catalog(rows), out / "catalog.parquet")


if __name__ == "__main__":
    main()
