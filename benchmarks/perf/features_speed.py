"""ITSS feature extraction speed: sequences/s and scans/s with 1 and 2 Ray Data workers.

    python benchmarks/perf/features_speed.py [--kitti ../shared/data/kitti] [--sequences 00 01 ...] [--repeat 1]

Runs the Ray Data feature job (``pipeline.features.compute_features``: trajectory features from
all ground-truth poses + s_o from the scans, streamed) over a catalog of the real KITTI slice
with ``concurrency`` 1 and 2 (Ray started once with 2 CPUs, outside the timing; a warm-up
job first), plus the same work in-process without Ray. ``--repeat k`` lists each sequence k
times (distinct row ids, same files) for a longer job. scans/s counts the scans read for s_o
(each pair on the stride chain reads one new scan after the first).

Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pyarrow as pa  # noqa: E402

from activelo_dist.data.catalog import build_catalog  # noqa: E402
from activelo_dist.data.features_io import FeatureParams  # noqa: E402
from activelo_dist.pipeline.features import compute_features  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def scans_read(table: pa.Table) -> int:
    # stride-1 chain of n pairs reads n + 1 scans (one kept from the previous pair)
    return sum(p + 1 if p else 0 for p in table.column("n_scan_pairs").to_pylist())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kitti", default=str(Path(__file__).resolve().parents[3] / "shared/data/kitti"))
    ap.add_argument("--sequences", nargs="*", default=None)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    catalog = build_catalog(args.kitti, sequence_ids=args.sequences)
    if args.repeat > 1:
        catalog = pa.concat_tables([catalog] * args.repeat)
    params = FeatureParams()
    n_seq = catalog.num_rows

    import ray

    from activelo_dist.config import RayConfig
    from activelo_dist.pipeline.ray_utils import init_ray

    init_ray(RayConfig(num_cpus=2))
    compute_features(catalog.slice(0, 2), params, use_ray=True, concurrency=2)  # warm-up: workers, imports

    results = {}
    t0 = time.perf_counter()
    local = compute_features(catalog, params, use_ray=False)
    results["local"] = time.perf_counter() - t0
    n_scans = scans_read(local)
    for workers in (1, 2):
        t0 = time.perf_counter()
        table = compute_features(catalog, params, use_ray=True, concurrency=workers)
        results[workers] = time.perf_counter() - t0
        assert table.column("s_o").to_pylist() == local.column("s_o").to_pylist()
    ray.shutdown()

    print(f"{'run':<8} {'seconds':>8} {'seq/s':>7} {'scans/s':>8}")
    for k, s in results.items():
        print(f"{str(k):<8} {s:>8.2f} {n_seq / s:>7.2f} {n_scans / s:>8.2f}")
    summary = {
        "benchmark": "features_speed",
        "sequences": n_seq,
        "scans_read": n_scans,
        "points_per_scan_mean": round(sum(local.column("n_points").to_pylist())
                                      / max(1, sum(local.column("n_scan_pairs").to_pylist())), 1),
        "local_seconds": round(results["local"], 3),
        "workers1_seconds": round(results[1], 3),
        "workers2_seconds": round(results[2], 3),
        "workers1_sequences_per_s": round(n_seq / results[1], 3),
        "workers2_sequences_per_s": round(n_seq / results[2], 3),
        "workers1_scans_per_s": round(n_scans / results[1], 3),
        "workers2_scans_per_s": round(n_scans / results[2], 3),
        "speedup_2_over_1": round(results[1] / results[2], 3),
        "cpu_count": os.cpu_count(),
    }
    harness.report(summary)


if __name__ == "__main__":
    main()
