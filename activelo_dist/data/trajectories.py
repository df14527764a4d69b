"""Estimated trajectories beside the ground truth: ``<root>/poses_est/<method>/<id>.txt``.

``write_estimate`` turns an odometry's poses of the scans present (``T_world_lidar [n_scans, 4,
4]``, the first the identity) into a KITTI pose file with one line per frame 0..last scan frame
(camera convention through the sequence's ``Tr``, like the ground truth), so that
``KittiSequence.trajectory`` reads it exactly as it reads ``poses/<id>.txt``. Frames without a scan
between two scans are interpolated on SE(3) (by frame number); frames before the first scan take
its pose. It never writes into ``poses/``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from activelo_dist.core.se3 import interpolate_poses
from activelo_dist.data.catalog import pose_sources, validate_catalog
from activelo_dist.data.kitti import KittiSequence, write_kitti_poses
from activelo_dist.errors import DataError

METHODS = ("kiss-icp", "net")


def estimate_label(method: str) -> str:
    return f"estimated:{method}"


def frame_poses(frames: np.ndarray, T_scans: np.ndarray) -> np.ndarray:
    """Poses of frames 0..frames[-1] from the poses of the scan ``frames``. ``-> [frames[-1] + 1, 4, 4]``."""
    frames = np.asarray(frames, dtype=np.int64)
    if len(frames) != len(T_scans) or len(frames) == 0:
        raise DataError(f"trajectory estimate: {len(T_scans)} poses for {len(frames)} scans")
    q = np.arange(int(frames[0]), int(frames[-1]) + 1, dtype=np.float64)
    T = interpolate_poses(frames.astype(np.float64), T_scans, q)
    return np.concatenate([np.repeat(T[:1], int(frames[0]), axis=0), T])


def write_estimate(root: str | Path, sequence_id: str, method: str, T_scans: np.ndarray, point_columns: int = 4) -> Path:
    """Write ``poses_est/<method>/<id>.txt`` (atomically) from the poses of the scans present."""
    seq = KittiSequence(root, sequence_id, point_columns)
    path = seq.estimate_path(method)
    if path.resolve() == seq.poses_path.resolve():
        raise DataError(f"{path}: an estimate is never written over the ground truth")
    return write_kitti_poses(path, frame_poses(seq.scan_frames, np.asarray(T_scans, dtype=np.float64)), seq.Tr)


def with_estimates(catalog: pa.Table, method: str, estimated: dict[str, float]) -> pa.Table:
    """The catalog with ``pose_source = estimated:<method>`` and ``length_m`` (the estimate's
    length) on the rows of ``estimated`` (sequence id → length); ground-truth rows keep theirs."""
    ids = catalog.column("sequence_id").to_pylist()
    src = pose_sources(catalog)
    length = catalog.column("length_m").to_pylist()
    for i, sid in enumerate(ids):
        if sid in estimated and src[i] in ("none",) + tuple(estimate_label(m) for m in METHODS):
            src[i], length[i] = estimate_label(method), float(estimated[sid])
    out = catalog
    for name, values, typ in (("pose_source", src, pa.string()), ("length_m", length, pa.float64())):
        arr = pa.array(values, typ)
        out = (out.set_column(out.column_names.index(name), name, arr) if name in out.column_names
               else out.append_column(name, arr))
    return validate_catalog(out, "catalog")
