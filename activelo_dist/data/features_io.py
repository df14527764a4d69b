"""ITSS features of one sequence on disk: trajectory part from the poses (core/trajectory.py),
outlier proportion s_o (Eq. 6-7) from the scans, read one at a time.

``sequence_features(root, sequence_id, params)`` runs without Ray; the Ray Data job in
``pipeline/features.py`` calls it once per catalog row. Memory is bounded by two scans and one
KD-tree whatever the sequence or pool size: scans are read in frame order with
``KittiSequence.load_scan`` and only the previous one is kept.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from activelo_dist.core.se3 import se3_inverse
from activelo_dist.core.trajectory import (
    TrajectoryParams,
    outlier_proportion,
    pair_outliers,
    params_hash,
    scan_pair_plan,
    trajectory_features,
)
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.errors import DataError

if TYPE_CHECKING:  # annotation only: this layer takes plain parameters, the config stays in the caller
    from activelo_dist.config import DataConfig, ITSSConfig

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FeatureParams:
    """Everything that determines a sequence's features (recorded in features.parquet)."""

    resample_step_m: float = 1.0
    window_m: float = 20.0
    turn_threshold_deg: float = 30.0
    nms_radius_m: float = 20.0
    stop_gate_m: float = 0.2
    lidar_rate_hz: float = 10.0
    outlier_eps_m: float = 0.3  # ε of Eq. 6
    frame_stride: int = 1  # scan pairs (f, f + stride) on the chain f0, f0 + stride, …
    max_scan_pairs: int = 0  # 0 = every pair of the chain; else that many, evenly spread
    point_columns: int = 4
    # where the trajectory comes from: "auto" ground truth where it exists, else an estimate
    # (poses_est/<method>/); "gt" only the pose file; "estimated" only an estimate
    trajectory_source: str = "auto"

    def trajectory(self) -> TrajectoryParams:
        return TrajectoryParams(
            resample_step_m=self.resample_step_m,
            window_m=self.window_m,
            turn_threshold_deg=self.turn_threshold_deg,
            nms_radius_m=self.nms_radius_m,
            stop_gate_m=self.stop_gate_m,
            lidar_rate_hz=self.lidar_rate_hz,
        )

    def as_dict(self) -> dict:
        return asdict(self)

    def hash(self) -> str:
        d = self.as_dict()
        if d["trajectory_source"] == "auto":  # the one behaviour before the key existed: same caches
            del d["trajectory_source"]
        return params_hash(d)

    @classmethod
    def from_any(cls, params: FeatureParams | dict | None) -> FeatureParams:
        if params is None:
            return cls()
        if isinstance(params, FeatureParams):
            return params
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(params) - names)
        if unknown:
            raise ValueError(f"unknown feature parameters {unknown}; expected a subset of {sorted(names)}")
        return cls(**params)


def feature_params_from_config(itss_cfg: ITSSConfig, data_cfg: DataConfig) -> FeatureParams:
    """Factory: unpack the itss and data config sections into plain parameters."""
    return FeatureParams(
        resample_step_m=itss_cfg.resample_step_m,
        window_m=itss_cfg.window_m,
        turn_threshold_deg=itss_cfg.turn_threshold_deg,
        nms_radius_m=itss_cfg.nms_radius_m,
        stop_gate_m=itss_cfg.stop_gate_m,
        lidar_rate_hz=data_cfg.lidar_rate_hz,
        outlier_eps_m=itss_cfg.outlier_eps_m,
        frame_stride=itss_cfg.frame_stride,
        max_scan_pairs=itss_cfg.max_scan_pairs,
        point_columns=data_cfg.point_columns,
        trajectory_source=itss_cfg.trajectory_source,
    )


def sequence_outliers(seq: KittiSequence, params: FeatureParams, T_world_lidar: np.ndarray | None = None) -> dict:
    """s_o of a sequence (Eq. 6-7) over its planned scan pairs, streaming.

    Returns ``{"s_o", "n_outliers", "n_points", "n_scan_pairs", "outlier_seconds"}``; ``s_o`` is
    NaN when the sequence has no pair of present scans at the stride.
    """
    t0 = time.perf_counter()
    plan = scan_pair_plan(seq.scan_frames, params.frame_stride, params.max_scan_pairs)
    if T_world_lidar is None:
        T_world_lidar = seq.poses  # [N, 4, 4]
    n_out_total = 0
    n_pts_total = 0
    prev_frame: int | None = None
    prev_scan: np.ndarray | None = None
    for f_i, f_j in plan:
        for f in (f_i, f_j):
            if f >= len(T_world_lidar):
                raise DataError(f"{seq.scan_path(f)}: frame {f} has no pose (the trajectory has {len(T_world_lidar)} poses)")
        # keep only the previous scan: reuse it when this pair starts where the last one ended
        Q_i = prev_scan if prev_scan is not None and prev_frame == f_i else seq.load_scan(f_i)[:, :3]
        Q_j = seq.load_scan(f_j)[:, :3]
        T_i_j = se3_inverse(T_world_lidar[f_i]) @ T_world_lidar[f_j]  # relative pose, frame j in frame i
        n_out, n_pts = pair_outliers(Q_i, Q_j, T_i_j, params.outlier_eps_m)  # Eq. 6
        n_out_total += n_out
        n_pts_total += n_pts
        prev_frame, prev_scan = f_j, Q_j
        del Q_i
    return {
        "s_o": outlier_proportion(n_out_total, n_pts_total),  # Eq. 7
        "n_outliers": int(n_out_total),
        "n_points": int(n_pts_total),
        "n_scan_pairs": len(plan),
        "outlier_seconds": time.perf_counter() - t0,
    }


def sequence_features(root, sequence_id: str, params: FeatureParams | dict | None = None) -> dict:
    """Every per-sequence ITSS quantity of ``root/sequences/<sequence_id>`` as one flat row.

    Trajectory features come from all poses (LiDAR frame) of the trajectory ``params.trajectory_source``
    picks (``KittiSequence.trajectory``: ground truth, else an estimate); s_o from the scans present.
    ``trajectory_source`` of the row says which ("gt" or "estimated:<method>"). Pool-level scores
    (F_Var, F_Impor) are added later over the whole pool.
    """
    p = FeatureParams.from_any(params)
    seq = KittiSequence(root, str(sequence_id), p.point_columns)
    T_world_lidar, source = seq.trajectory(p.trajectory_source)
    if len(T_world_lidar) < 2:
        raise DataError(f"{seq.poses_path}: sequence {sequence_id} has {len(T_world_lidar)} pose(s) ({source}); "
                        "ITSS needs at least 2")
    t0 = time.perf_counter()
    traj = trajectory_features(T_world_lidar[:, :3, 3], p.trajectory())
    t_traj = time.perf_counter() - t0
    out = sequence_outliers(seq, p, T_world_lidar)
    row = {"sequence_id": str(sequence_id), "trajectory_source": source, **traj.as_row(), **out, "trajectory_seconds": t_traj,
           "params_hash": p.hash(), **{f"param_{k}": v for k, v in p.as_dict().items()}}
    logger.debug("%s: %d nodes, s_o=%.4f over %d pairs", sequence_id, row["n_nodes"], row["s_o"], row["n_scan_pairs"])
    return row
