"""Per split / group figures of a pool, from its catalog: ``activelo data inspect --stats``.

One row per pool domain and per test/val group: sequences, metres per frame, the stretch the scans
cover, points per scan, falling-snow and moving-object shares, snow rate, scene types, bytes on
disk and the KITTI segments (100-800 m, every 10th frame) the sequences give. The columns a
synthetic pool's catalog adds (``scan_length_m``, ``mean_points``, ``snow_fraction``,
``dynamic_fraction``, ``scene``; docs/synth.md) are used where present, NaN otherwise. The table in
docs/synth.md comes from here.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa

from activelo_dist.core.metrics import KITTI_LENGTHS_M, segment_errors
from activelo_dist.data.kitti import load_poses_file


def _group_key(row: dict) -> str:
    return f"pool {row['domain']}" if row["split"] == "pool" else f"{row['split']} {row['group']}"


def _folder_bytes(folder: Path) -> int:
    total = 0
    for dirpath, _dirs, files in os.walk(folder):
        for name in files:
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:
                pass
    return total


def _segments(row: dict) -> int | None:
    """KITTI evaluation segments of a sequence with ground truth (None without it)."""
    if row.get("pose_source", "gt") != "gt":
        return None
    path = Path(row["root"]) / "poses" / f"{row['sequence_id']}.txt"
    if not path.is_file():
        return None
    T = load_poses_file(path)
    return len(segment_errors(T, T, KITTI_LENGTHS_M, 10)) if len(T) > 1 else 0


def summarise_group(rows: list[dict]) -> dict:
    def col(name: str) -> np.ndarray:
        return np.array([float(r.get(name) or 0.0) for r in rows])

    def share(name: str, agg) -> float:
        return 100 * float(agg(col(name))) if name in rows[0] else float("nan")

    # the stretch the scans cover (a KITTI replay keeps every pose of the drive, scans for a window)
    scanned = col("scan_length_m") if "scan_length_m" in rows[0] else col("length_m")
    step = scanned / np.maximum(col("n_scans") - 1, 1)
    segs = [s for s in (_segments(r) for r in rows) if s is not None]
    return {
        "n": len(rows),
        "m_per_frame": float(step.mean()), "m_per_frame_min": float(step.min()), "m_per_frame_max": float(step.max()),
        "length_min_m": float(scanned.min()), "length_max_m": float(scanned.max()),
        "points_per_scan": float(col("mean_points").mean()) if "mean_points" in rows[0] else float("nan"),
        "snow_pct": share("snow_fraction", np.mean), "snow_pct_max": share("snow_fraction", np.max),
        "dynamic_pct": share("dynamic_fraction", np.mean),
        "snow_rate_min": float(col("snow_rate").min()), "snow_rate_max": float(col("snow_rate").max()),
        "scenes": dict(Counter(str(r.get("scene") or "?") for r in rows)),
        "bytes": sum(_folder_bytes(Path(r["root"]) / "sequences" / r["sequence_id"]) for r in rows),
        "segments_min": min(segs) if segs else None,
        "segments_median": float(np.median(segs)) if segs else None,
    }


def catalog_stats(table: pa.Table) -> dict[str, dict]:
    """``{"pool general": {...}, "test snowy_1": {...}, ...}``, sorted by key."""
    groups: dict[str, list[dict]] = {}
    for r in table.to_pylist():
        groups.setdefault(_group_key(r), []).append(r)
    return {k: summarise_group(v) for k, v in sorted(groups.items())}


def _fmt(v: float, spec: str, unit: str = "") -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:{spec}}{unit}"


def stats_markdown(groups: dict[str, dict]) -> str:
    lines = ["| split / group | n | m/frame | scan length | points/scan | falling snow | moving objects | snow rate "
             "| scenes | on disk | KITTI segments |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for k, s in groups.items():
        scenes = ", ".join(f"{n} {t}" for t, n in sorted(s["scenes"].items()))
        segs = "-" if s["segments_min"] is None else f"min {s['segments_min']}, median {s['segments_median']:g}"
        lines.append(
            f"| {k} | {s['n']} | {s['m_per_frame']:.2f} ({s['m_per_frame_min']:.2f}-{s['m_per_frame_max']:.2f}) | "
            f"{s['length_min_m']:.0f}-{s['length_max_m']:.0f} m | {_fmt(s['points_per_scan'] / 1e3, '.1f', 'k')} | "
            f"{_fmt(s['snow_pct'], '.1f', ' %')} (max {_fmt(s['snow_pct_max'], '.1f')}) | "
            f"{_fmt(s['dynamic_pct'], '.1f', ' %')} | {s['snow_rate_min']:.2f}-{s['snow_rate_max']:.2f} mm/h | "
            f"{scenes} | {s['bytes'] / 1e6:.1f} MB | {segs} |")
    return "\n".join(lines)


def stats_flat(groups: dict[str, dict]) -> dict:
    """The figures as one flat JSON object (``<group>_<figure>``, units in the names)."""
    flat: dict = {}
    for k, s in groups.items():
        tag = k.replace(" ", "_")
        pts = s["points_per_scan"]
        flat.update({f"{tag}_n": s["n"], f"{tag}_snow_pct": round(s["snow_pct"], 2) if np.isfinite(s["snow_pct"]) else None,
                     f"{tag}_m_per_frame": round(s["m_per_frame"], 3),
                     f"{tag}_points_per_scan": round(pts) if np.isfinite(pts) else None,
                     f"{tag}_bytes": s["bytes"], f"{tag}_segments_min": s["segments_min"]})
    return flat
