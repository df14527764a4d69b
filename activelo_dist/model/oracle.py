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
- ``oracle_gain`` (only where asked: the ``oracle_gain`` strategy): what training on the sequence
  would do to the true pose error on the ``val`` split, to first order. One gradient step of size
  ``eta`` on the sequence's training loss ``L_c`` changes the val error ``E`` by ``-eta <grad E,
  grad L_c>``; the column is the cosine of the two gradients (> 0: the step lowers the val error),
  so it ranks what a sequence teaches, not how hard it is. ``oracle_gain_dot`` is the inner
  product itself (both gradients means over pairs). The val error ``E`` is either the mean over all
  val pairs (``gain_objective="pooled"``: the sequences with the largest errors weigh most) or the
  mean over val sequences of the log of each one's mean error (``"log_sequence"``: the benchmark's
  endpoint, a mean log ratio per sequence, weighs each sequence by its relative change, so its
  gradient is ``mean_s grad E_s / E_s``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from activelo_dist.core.se3 import rotation_angle
from activelo_dist.model.scoring import PairScorer, expand_pairs

ORACLE_COLUMNS = ["sequence_id", "oracle_error", "oracle_r_err_deg", "oracle_reducible_m", "oracle_gain",
                  "oracle_gain_dot", "n_pairs"]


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


def supervised_error_rows(out: dict, batch: dict) -> torch.Tensor:
    """The true pose error of a batch (``model/loss.supervised_pose_error``, the training loss's
    supervised term): what the val gradient of ``oracle_gain`` descends."""
    from activelo_dist.model.loss import supervised_pose_error

    if batch.get("T_gt") is None:
        raise ValueError("oracle_gain: a val pair without a finite ground-truth pose")
    return supervised_pose_error(out["T"], batch["T_gt"])


def training_objective(loss) -> Callable[[dict, dict], torch.Tensor]:
    """The unsupervised training loss of a batch (``loss``: ``LossParams``), as training computes it
    without augmentation and without ground truth."""
    from activelo_dist.model.loss import odometry_loss

    def objective(out: dict, batch: dict) -> torch.Tensor:
        return odometry_loss(out, batch["tgt_xyz"], loss, None, batch.get("src_loss_xyz"),
                             batch.get("src_loss_planarity"))[0]

    return objective


def mean_gradient(model: torch.nn.Module, loader, rows: list[dict], objective, batch_size: int = 8,
                  with_value: bool = False):
    """The gradient of ``objective`` averaged over the pair ``rows`` (``PairLoader`` rows), w.r.t. every
    parameter of ``model``, flattened (float64); ``with_value``: ``(gradient, mean objective)``. The
    net runs in training mode (its forward then takes the path training takes); it has no batch
    statistics, so nothing in it changes."""
    from activelo_dist.model.pairs import forward_batch

    was_training = model.training
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    for p in params:
        p.grad = None
    n, total = 0, 0.0
    try:
        for k in range(0, len(rows), max(1, int(batch_size))):
            chunk = rows[k:k + max(1, int(batch_size))]
            batch = loader.batch_from_rows(chunk)
            value = objective(forward_batch(model, batch), batch) * len(chunk)
            value.backward()
            total += float(value.detach())
            n += len(chunk)
        g = np.concatenate([(p.grad if p.grad is not None else torch.zeros_like(p)).detach().double().reshape(-1).numpy()
                            for p in params])
    finally:
        for p in params:
            p.grad = None
        model.train(was_training)
    return (g / max(1, n), total / max(1, n)) if with_value else g / max(1, n)


def gradient_gain(g_val: np.ndarray, g_seq: np.ndarray) -> tuple[float, float]:
    """``(cosine, inner product)`` of the val error's gradient and a sequence's training-loss
    gradient: > 0 where a descent step on the sequence lowers the val error (first order)."""
    dot = float(np.dot(g_val, g_seq))
    norm = float(np.linalg.norm(g_val) * np.linalg.norm(g_seq))
    return (dot / norm if norm > 0 else float("nan")), dot


class OracleScorer(PairScorer):
    """Ray Data callable: catalog rows (root, sequence_id) -> per sequence the mean true translation
    error and the mean reducible error (``loss``: the ``train`` section's ``LossParams`` as a dict).

    ``gain_val``: ``(root, sequence_id)`` of the val split's sequences; given, each sequence also
    gets ``oracle_gain`` (module docstring): the val error's gradient is taken once per actor over
    ``gain_val_pairs`` evenly spaced pairs of each val sequence, and each scored sequence's
    training-loss gradient over ``gain_pairs`` evenly spaced pairs of it (0: all). ``gain_objective``:
    the val error whose gradient that is, ``"pooled"`` or ``"log_sequence"`` (module docstring)."""

    GAIN_OBJECTIVES = ("pooled", "log_sequence")

    def __init__(self, checkpoint: str | None, *args, stride: int = 1, max_pairs: int = 0, loss: dict | None = None,
                 gain_val: list | None = None, gain_val_pairs: int = 48, gain_pairs: int = 48,
                 gain_objective: str = "pooled", **kwargs):
        from activelo_dist.config import LossParams

        super().__init__(checkpoint, *args, **kwargs)
        self.stride, self.max_pairs = stride, max_pairs
        self.loss = LossParams(**(loss or {}))
        self.gain_val = [(str(r), str(s)) for r, s in (gain_val or [])]
        self.gain_val_pairs, self.gain_pairs = int(gain_val_pairs), int(gain_pairs)
        if gain_objective not in self.GAIN_OBJECTIVES:
            raise ValueError(f"oracle_gain: gain_objective {gain_objective!r} is not one of {self.GAIN_OBJECTIVES}")
        self.gain_objective = gain_objective
        self._gain_model: torch.nn.Module | None = None
        self._g_val: np.ndarray | None = None
        if self.gain_val:
            from activelo_dist.model.infer import load_checkpoint
            from activelo_dist.model.pairs import PairLoader

            if checkpoint is None:
                raise ValueError("oracle_gain needs the model's checkpoint (its gradients), not a predictor")
            net, _ = load_checkpoint(checkpoint)
            self._gain_model = net
            self._loader = PairLoader(self.cache, net.params, 256, self.loss.loss_source_points)

    def _net(self) -> torch.nn.Module:
        if self._gain_model is None:
            raise ValueError("oracle_gain: this scorer was built without gain_val (the val split's sequences)")
        return self._gain_model

    def _val_gradient(self) -> np.ndarray:
        if self._g_val is None:
            from activelo_dist.model.pairs import sequence_pairs

            per = [sequence_pairs(root, sid, 1, self.gain_val_pairs, self.point_columns) for root, sid in self.gain_val]
            rows = [r for seq in per for r in seq]
            if not rows or not all(np.isfinite(r["T_gt"]).all() for r in rows):
                raise ValueError(f"oracle_gain: the val sequences {[s for _, s in self.gain_val]} need ground-truth poses")
            if self.gain_objective == "pooled":
                self._g_val = mean_gradient(self._net(), self._loader, rows, supervised_error_rows)
            else:  # d/dθ mean_s log E_s = mean_s (grad E_s) / E_s
                parts = []
                for (_, sid), seq in zip(self.gain_val, per, strict=True):
                    if not seq:
                        raise ValueError(f"oracle_gain: the val sequence {sid} has no frame pair")
                    g, e = mean_gradient(self._net(), self._loader, seq, supervised_error_rows, with_value=True)
                    if not e > 0:
                        raise ValueError(f"oracle_gain: the val sequence {sid} has zero error, no log objective")
                    parts.append(g / e)
                self._g_val = np.mean(parts, axis=0)
        return self._g_val

    def gain(self, root: str, sid: str) -> tuple[float, float]:
        """``(oracle_gain, oracle_gain_dot)`` of one sequence, over ``gain_pairs`` of its pairs."""
        from activelo_dist.model.pairs import sequence_pairs

        rows = sequence_pairs(root, sid, self.stride, self.gain_pairs, self.point_columns)
        if not rows:
            return float("nan"), float("nan")
        g = mean_gradient(self._net(), self._loader, rows, training_objective(self.loss))
        return gradient_gain(self._val_gradient(), g)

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
            gain = self.gain(str(root), str(sid)) if self.gain_val and pairs else (float("nan"), float("nan"))
            out["oracle_gain"].append(gain[0])
            out["oracle_gain_dot"].append(gain[1])
            out["n_pairs"].append(len(t_err))
        return {k: np.asarray(v) for k, v in out.items()}
