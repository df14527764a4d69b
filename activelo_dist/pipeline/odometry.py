"""`activelo odometry`: run a trained net as odometry over one drive, with or without ground truth.

``run_odometry`` reads the scans of one KITTI-layout sequence in order, registers each (against a
local map, ``model.local_map``, or frame to frame), and writes into the output folder:

- ``poses_kitti.txt``: one line per scan, the 3x4 pose row-major (KITTI / evo ``kitti`` format), in
  the camera-0 convention of the KITTI ground truth when the sequence has a ``calib.txt`` (as
  ``activelo evaluate``'s pose files; ``evo_ape kitti poses/<id>.txt poses_kitti.txt``), in the
  LiDAR frame otherwise;
- ``poses_tum.txt``: ``timestamp tx ty tz qx qy qz qw`` per scan (evo ``tum`` format), the LiDAR
  poses ``T_world_lidar``, timestamps from ``times.txt`` (10 Hz where there is none);
- ``trajectory.png``: top-down x-y of the estimate (and the ground truth, when there is one);
- ``map.ply`` (``write_map``, local_map mode): the final local map's points in the world (LiDAR) frame;
- ``summary.json``: mode, scans, frames/s, the cost of each part, and the metrics with ground truth.

Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from activelo_dist.data.kitti import KittiSequence, lidar_to_cam
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

MODES = ("local_map", "frame_to_frame")


def resolve_source(source: str | Path, sequence: str | None = None) -> tuple[str, str]:
    """``(root, sequence_id)`` of SOURCE: a sequence folder (``<root>/sequences/<id>`` with ``velodyne/``),
    a KITTI root with ``sequence``, or a catalog (``.parquet``) with ``sequence`` (or holding one sequence)."""
    src = Path(source).expanduser()
    if not src.exists():
        raise DataError(f"{src}: source not found (a KITTI-layout sequence folder, or a catalog with --sequence)")
    if src.is_file():
        if src.suffix != ".parquet":
            raise DataError(f"{src}: not a sequence folder or a catalog (.parquet)")
        from activelo_dist.data.catalog import read_catalog

        rows = read_catalog(src).select(["sequence_id", "root"]).to_pylist()
        if sequence is None:
            if len(rows) != 1:
                raise DataError(f"{src}: the catalog holds {len(rows)} sequences; name one with --sequence")
            return str(rows[0]["root"]), str(rows[0]["sequence_id"])
        hit = [r for r in rows if str(r["sequence_id"]) == str(sequence)]
        if not hit:
            raise DataError(f"{src}: no sequence {sequence!r} in the catalog ({len(rows)} sequences)")
        return str(hit[0]["root"]), str(sequence)
    if sequence is not None and (src / "sequences" / sequence).is_dir():
        return str(src), str(sequence)
    if (src / "velodyne").is_dir() or src.parent.name == "sequences":
        if sequence is not None and sequence != src.name:
            raise DataError(f"{src}: a sequence folder of sequence {src.name!r}, but --sequence {sequence!r}")
        return str(src.parent.parent), src.name
    if (src / "sequences").is_dir():
        raise DataError(f"{src}: a KITTI root; name the sequence with --sequence (or pass {src}/sequences/<id>)")
    raise DataError(f"{src}: no velodyne/ folder: not a KITTI-layout sequence folder (<root>/sequences/<id>/velodyne)")


def tum_lines(times: np.ndarray, T: np.ndarray) -> str:
    """evo's TUM format: ``timestamp tx ty tz qx qy qz qw`` per pose."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(T)[:, :3, :3]).as_quat()  # x, y, z, w
    t = np.asarray(T)[:, :3, 3]
    return "".join(f"{s:.6f} " + " ".join(f"{v:.9f}" for v in (*p, *r)) + "\n" for s, p, r in zip(times, t, q, strict=True))


def kitti_lines(T: np.ndarray) -> str:
    """evo's KITTI format: the first 3 rows of each pose, row-major, 12 numbers a line."""
    rows = np.asarray(T)[:, :3, :].reshape(len(T), 12)
    return "".join(" ".join(f"{v:.9e}" for v in r) + "\n" for r in rows)


def _write_text(path: Path, text: str) -> Path:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def _plot(path: Path, T: np.ndarray, T_gt: np.ndarray | None, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
    if T_gt is not None:
        T = T_gt[0] @ np.linalg.inv(T[0]) @ T  # anchored at the first ground-truth pose
        ax.plot(T_gt[:, 0, 3], T_gt[:, 1, 3], "k-", lw=1.5, label="ground truth")
    ax.plot(T[:, 0, 3], T[:, 1, 3], "r--" if T_gt is not None else "r-", lw=1.2, label="estimate")
    ax.plot(T[0, 0, 3], T[0, 1, 3], "ko", ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, alpha=0.3)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def run_odometry(
    checkpoint: str | Path,
    source: str | Path,
    out_dir: str | Path,
    mode: str = "local_map",
    sequence: str | None = None,
    local_map: dict | None = None,
    point_columns: int = 4,
    write_map: bool = False,
    progress: Callable[[int, int, float], None] | None = None,
) -> dict:
    """Odometry of one sequence; writes the files above into ``out_dir``; returns the summary."""
    if mode not in MODES:
        raise DataError(f"--mode must be one of {MODES}, got {mode!r}")
    root, sid = resolve_source(source, sequence)  # the source first (cheap), then the checkpoint: both before any work
    seq = KittiSequence(root, sid, point_columns)
    frames = [int(f) for f in seq.scan_frames]
    if not frames:
        raise DataError(f"{seq.velodyne_dir}: no scans (NNNNNN.bin) for sequence {sid}")
    if len(frames) < 2:
        raise DataError(f"{seq.velodyne_dir}: one scan only (frame {frames[0]}); odometry needs at least 2")
    import torch

    from activelo_dist.config import LocalMapConfig
    from activelo_dist.data.preprocess import PreprocessParams, ScanCache
    from activelo_dist.model.infer import load_checkpoint, predict_scans
    from activelo_dist.model.local_map import LocalMapOdometry, scan_source, source_params
    from activelo_dist.model.pairs import with_tree

    model, meta = load_checkpoint(checkpoint)
    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    lm = LocalMapConfig.from_dict(local_map or {})
    pp = source_params(meta, lm) if mode == "local_map" else PreprocessParams.from_dict(meta.get("preprocess", {}))
    # one pass: every scan preprocessed once, in memory (local_map: normals only where the map keeps points)
    cache = scan_source(pp, lm, None, point_columns) if mode == "local_map" else ScanCache(None, pp, point_columns)
    timings = {"preprocess": 0.0}
    odo = None
    poses: list[np.ndarray] = []
    t0 = time.perf_counter()
    if mode == "local_map":
        odo = LocalMapOdometry(model, lm, pp.max_range_m, "net", timings)
    prev = None
    T_last: np.ndarray | None = None
    for i, f in enumerate(frames):
        ta = time.perf_counter()
        try:
            scan = cache.get(root, sid, f)
        except DataError as exc:
            raise DataError(f"{seq.scan_path(f)}: {exc}") from None
        timings["preprocess"] += time.perf_counter() - ta
        if odo is not None:
            poses.append(odo.register(scan))
        else:
            scan = with_tree(scan)
            if prev is None:
                poses.append(np.eye(4))
            else:
                tb = time.perf_counter()
                T_rel = predict_scans(model, [scan], [prev], None if T_last is None else T_last[None])[0]
                timings["register"] = timings.get("register", 0.0) + time.perf_counter() - tb
                T_last = T_rel
                poses.append(poses[-1] @ T_rel)
            prev = scan
        if progress is not None:
            progress(i + 1, len(frames), time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    T = np.stack(poses)
    summary: dict = {"sequence_id": sid, "root": root, "mode": mode, "checkpoint": str(checkpoint),
                     "n_scans": len(frames), "seconds": seconds, "frames_per_s": len(frames) / max(seconds, 1e-9),
                     "ms_per_scan": {k: 1000.0 * v / len(frames) for k, v in timings.items()}}
    Tr = seq.Tr if seq.calib_path.is_file() else None
    times = seq.times[frames] if seq.times_path.is_file() else np.asarray(frames, dtype=np.float64) / 10.0
    files = {
        "kitti": _write_text(out / "poses_kitti.txt", kitti_lines(T if Tr is None else lidar_to_cam(T, Tr))),
        "tum": _write_text(out / "poses_tum.txt", tum_lines(times, T)),
    }
    T_gt = None
    if seq.poses_path.is_file():
        from activelo_dist.core.metrics import KITTI_LENGTHS_M
        from activelo_dist.pipeline.evaluate import evaluate_poses

        seq.check_scans_have_poses()
        summary["metrics"] = evaluate_poses(seq, T, KITTI_LENGTHS_M, 10).summary()
        T_gt = seq.poses[frames]
    files["png"] = _plot(out / "trajectory.png", T, T_gt, f"{sid} ({mode})")
    if write_map and odo is not None:
        from activelo_dist.data.local_map import write_ply

        write_ply(out / "map.ply", odo.map.xyz)
        files["map"] = out / "map.ply"
        summary["map_points"] = len(odo.map)
    summary["files"] = {k: str(v) for k, v in files.items()}
    _write_text(out / "summary.json", json.dumps(summary, indent=1, default=float) + "\n")
    return summary
