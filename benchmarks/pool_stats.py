"""Per split / group figures of a synthetic pool, from its catalog (the table in docs/synth.md).

    python benchmarks/pool_stats.py --catalog POOL/catalog.parquet

Prints a markdown table (n, m/frame, scan length, points per scan, falling-snow and moving-object
shares, snow rate, scene types) and, as the last line, one JSON object of the same figures.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np

from activelo_dist.data.catalog import read_catalog


def rows_by_group(table) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in table.to_pylist():
        key = f"pool {r['domain']}" if r["split"] == "pool" else f"test {r['group']}"
        out.setdefault(key, []).append(r)
    return out


def summarise(rows: list[dict]) -> dict:
    def col(name):
        return np.array([float(r.get(name) or 0.0) for r in rows])

    # the stretch the scans cover (a KITTI replay keeps every pose of the drive, scans for a window)
    scanned = col("scan_length_m") if "scan_length_m" in rows[0] else col("length_m")
    step = scanned / np.maximum(col("n_scans") - 1, 1)
    return {
        "n": len(rows),
        "m_per_frame": float(step.mean()), "m_per_frame_min": float(step.min()), "m_per_frame_max": float(step.max()),
        "length_min_m": float(scanned.min()), "length_max_m": float(scanned.max()),
        "points_per_scan": float(col("mean_points").mean()) if "mean_points" in rows[0] else float("nan"),
        "snow_pct": 100 * float(col("snow_fraction").mean()) if "snow_fraction" in rows[0] else float("nan"),
        "snow_pct_max": 100 * float(col("snow_fraction").max()) if "snow_fraction" in rows[0] else float("nan"),
        "dynamic_pct": 100 * float(col("dynamic_fraction").mean()) if "dynamic_fraction" in rows[0] else float("nan"),
        "snow_rate_min": float(col("snow_rate").min()), "snow_rate_max": float(col("snow_rate").max()),
        "scenes": dict(Counter(r.get("scene", "?") for r in rows)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--catalog", required=True)
    args = ap.parse_args()
    groups = {k: summarise(v) for k, v in sorted(rows_by_group(read_catalog(args.catalog)).items())}
    print("| split / group | n | m/frame | scan length | points/scan | falling snow | moving objects | snow rate | scenes |")
    print("|---|---|---|---|---|---|---|---|---|")
    for k, s in groups.items():
        scenes = ", ".join(f"{n} {t}" for t, n in sorted(s["scenes"].items()))
        print(f"| {k} | {s['n']} | {s['m_per_frame']:.2f} ({s['m_per_frame_min']:.2f}-{s['m_per_frame_max']:.2f}) | "
              f"{s['length_min_m']:.0f}-{s['length_max_m']:.0f} m | {s['points_per_scan'] / 1e3:.1f}k | "
              f"{s['snow_pct']:.1f} % (max {s['snow_pct_max']:.1f}) | {s['dynamic_pct']:.1f} % | "
              f"{s['snow_rate_min']:.2f}-{s['snow_rate_max']:.2f} mm/h | {scenes} |")
    flat = {}
    for k, s in groups.items():
        tag = k.replace(" ", "_")
        flat.update({f"{tag}_n": s["n"], f"{tag}_snow_pct": round(s["snow_pct"], 2),
                     f"{tag}_m_per_frame": round(s["m_per_frame"], 3), f"{tag}_points_per_scan": round(s["points_per_scan"])})
    print(json.dumps(flat))


if __name__ == "__main__":
    main()
