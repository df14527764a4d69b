"""The oracle's measure: the current model's true pose error on pool sequences (ground truth).

A positive control for the benchmark, never part of AIS: the ``oracle`` strategy ranks the
remaining sequences by how wrong the model is on them, which only ground truth can tell. This
module is the one place on the selection side that reads a pool sequence's poses (AIS scoring in
``model/scoring.py`` reads scans only; ``tests/test_oracle.py`` holds both).

Two measures per sequence, means over the scored pairs:

- ``oracle_error``: the model's true translation error (m), what the ``oracle`` strategy ranks by;
- ``oracle_reducible_m``: the translation distance (m) from the model's prediction to the training
  loss's own minimiser started at the truth (``model/loss_minimum.py``), what ``oracle_reducible``
  ranks by. Training on a pair moves the net towards that minimiser, not towards the truth, so this
  is the part of the error that training on the sequence can remove. Where the loss itself is
  biased (open scenes: off-road terrain and vegetation seen at grazing angles pitch the minimum,
  docs/model.md), ``oracle_error`` counts the bias as error to learn; this one does not.
"""

from __future__ import annotations

import numpy as np

from activelo_dist.core.se3 import rotation_angle
from activelo_dist.model.scoring import PairScorer, expand_pairs

ORACLE_COLUMNS = ["sequence_id", "oracle_error", "oracle_r_err_deg", "oracle_reducible_m", "n_pairs"]


def pair_errors(T_pred: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pair: translation error (m) and rotation error (deg) of ``T_pred`` against ``T_gt`` ``[n, 4, 4]``."""
    E = np.linalg.inv(np.asarray(T_gt)) @ np.asarray(T_pred)
    return np.linalg.norm(E[:, :3, 3], axis=1), np.degrees(rotation_angle(E[:, :3, :3]))


def ground_truth_pairs(root: str, sequence_id: str, frames_i: np.ndarray, frames_j: np.ndarray,
                       point_columns: int = 4) -> np.ndarray:
    """``T_i_j [n, 4, 4]`` (LiDAR frame) of the given pairs from the sequence's pose file."""
    from activelo_dist.data.kitti import KittiSequence

    T = KittiSequence(root, sequence_id, point_columns).poses
    fi, fj = np.asarray(frames_i, int), np.asarray(frames_j, int)
    return np.linalg.inv(T[fi]) @ T[fj]


def reducible_errors(T_pred: np.ndarray, T_gt: np.ndarray, scans: list[tuple[dict, dict]], loss) -> np.ndarray:
    """Per pair: the translation distance (m) from ``T_pred`` to the training loss's minimiser started
    at ``T_gt`` (``scans``: the prepared ``(source, target)`` of each pair, the target with its tree;
    ``loss``: the ``LossParams`` the model trained with)."""
    from activelo_dist.model.loss_minimum import loss_minimiser

    out = np.empty(len(T_pred))
    for k, (src, tgt) in enumerate(scans):
        T_min = loss_minimiser(np.asarray(T_gt[k], dtype=np.float64), src, tgt, loss)
        out[k] = float(np.linalg.norm(np.asarray(T_pred[k], dtype=np.float64)[:3, 3] - T_min[:3, 3]))
    return out


class OracleScorer(PairScorer):
    """Ray Data callable: catalog rows (root, sequence_id) -> per sequence the mean true translation
    error and the mean reducible error (``loss``: the ``train`` section's ``LossParams`` as a dict)."""

    def __init__(self, *args, stride: int = 1, max_pairs: int = 0, loss: dict | None = None, **kwargs):
        from activelo_dist.config import LossParams

        super().__init__(*args, **kwargs)
        self.stride, self.max_pairs = stride, max_pairs
        self.loss = LossParams(**(loss or {}))

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out: dict[str, list] = {k: [] for k in ORACLE_COLUMNS}
        for root, sid in zip(batch["root"], batch["sequence_id"], strict=True):
            pairs = expand_pairs(str(root), str(sid), self.stride, self.max_pairs, self.point_columns)
            t_err = r_err = red = np.zeros(0)
            if pairs:
                from activelo_dist.model.pairs import with_tree

                rows = {key: np.asarray([p[key] for p in pairs]) for key in pairs[0]}
                T_pred = self.predict_pair_rows(rows)
                T_gt = ground_truth_pairs(str(root), str(sid), rows["frame_i"], rows["frame_j"], self.point_columns)
                t_err, r_err = pair_errors(T_pred, T_gt)
                memo: dict[int, dict] = {}
                for f in {*map(int, rows["frame_i"]), *map(int, rows["frame_j"])}:
                    memo[f] = with_tree(self.cache.get(str(root), str(sid), f, dense=True))
                # T_i_j maps frame j into frame i: j is the source, i the target
                red = reducible_errors(T_pred, T_gt, [(memo[int(j)], memo[int(i)]) for i, j in
                                                      zip(rows["frame_i"], rows["frame_j"], strict=True)], self.loss)
            out["sequence_id"].append(str(sid))
            out["oracle_error"].append(float(np.mean(t_err)) if len(t_err) else float("nan"))
            out["oracle_r_err_deg"].append(float(np.mean(r_err)) if len(r_err) else float("nan"))
            out["oracle_reducible_m"].append(float(np.mean(red)) if len(red) else float("nan"))
            out["n_pairs"].append(len(t_err))
        return {k: np.asarray(v) for k, v in out.items()}
