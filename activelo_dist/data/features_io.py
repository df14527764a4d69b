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
from typing import TYPE_CHECKING

import numpy as np

from activelo_dist.config import FeatureParams
from activelo_dist.core.se3 import se3_inverse
from activelo_dist.core.trajectory import (
    outlier_proportion,
    pair_outliers,
    scan_pair_plan,
    trajectory_features,
)
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.errors import DataError

if TYPE_CHECKING:  # annotation only: this layer takes plain parameters, the config stays in the caller
    from activelo_dist.config import DataConfig, ITSSConfig

logger = logging.getLogger(__name__)


def feature_params(params: FeatureParams | dict | None) -> FeatureParams:
    """``FeatureParams`` as given, from a dict of some of its keys (the others: defaults), or the defaults."""
    if params is None:
        return FeatureParams()
    if isinstance(params, FeatureParams):
        return params
    unknown = sorted(set(params) - set(FeatureParams.model_fields))
    if unknown:
        raise ValueError(f"unknown feature parameters {unknown}; expected a subset of {sorted(FeatureParams.model_fields)}")
    return FeatureParams.model_validate(params)


def feature_params_from_config(itss_cfg: ITSSConfig, data_cfg: DataConfig) -> FeatureParams:
    """Factory: the feature settings of the itss and data config sections."""
    return FeatureParams.from_sections(itss_cfg, data_cfg)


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
    p = feature_params(params)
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
