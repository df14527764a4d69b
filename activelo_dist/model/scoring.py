"""AIS scoring of frame pairs with a trained model (the torch side of Eq. 11-16).

``PairScorer`` holds the model once and scores rows of frame pairs. Each pair is scored on its
own (one forward batch of 1 + c inputs: the original pair and its c augmentations) with
augmentations seeded by (seed, round, sequence, pair), so a pair's score does not depend on the
batch it arrived in, on the number of workers or on the order of batches.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from activelo_dist.core.ais import (
    augmentation_std,
    normalised_inconsistency,
    pair_seed,
    prediction_inconsistency,
    sample_augmentations,
    scene_reconstruction,
    unaugment,
)

logger = logging.getLogger(__name__)

# predictor(src_xyz [B,N,3], tgt_xyz [B,N,3], src_normals [B,N,3], tgt_normals [B,N,3]) -> T_tgt_src [B,4,4];
# called with ``tgt_dense=[target scan dict] * B`` as well when the target scan has a dense cloud.
Predictor = Callable[..., np.ndarray]


@dataclass(frozen=True)
class ScoreParams:
    aug_scale: float = 0.5  # α of Eq. 16, in (0, 1)
    n_augmentations: int = 4  # c
    seed: int = 0
    round_idx: int = 0
    srl_max_residual_m: float = 0.5  # truncation of the point-to-plane residuals (core/ais.py)
    # "augmentation": each variance divided by the variance the augmentations themselves have
    # (core/ais.normalised_inconsistency), so PIL does not grow with speed; "none": Eq. 16 as is.
    pil_normalise: str = "augmentation"


def point_to_plane_abs(src_xyz: np.ndarray, tgt_xyz: np.ndarray, tgt_normals: np.ndarray, T: np.ndarray) -> np.ndarray:
    """|n · (T q_src − NN(T q_src))| for every source point. ``[N]``."""
    from activelo_dist.model.loss import point_to_plane_residuals

    with torch.no_grad():
        r = point_to_plane_residuals(
            torch.as_tensor(src_xyz[None], dtype=torch.float32),
            torch.as_tensor(tgt_xyz[None], dtype=torch.float32),
            torch.as_tensor(tgt_normals[None], dtype=torch.float32),
            torch.as_tensor(T[None], dtype=torch.float32),
        )
    return np.abs(r.detach().cpu().numpy()[0].astype(np.float64))


def score_pair(
    predictor: Predictor,
    src: dict,
    tgt: dict,
    sequence_id: str,
    pair_index: int,
    params: ScoreParams,
) -> dict:
    """SRL and PIL of one pair. ``src`` is frame j = i+1, ``tgt`` frame i (dicts with xyz, normals)."""
    rng = pair_seed(params.seed, params.round_idx, sequence_id, pair_index)
    src_xyz, src_n = np.asarray(src["xyz"], np.float64), np.asarray(src["normals"], np.float64)
    tgt_xyz, tgt_n = np.asarray(tgt["xyz"], np.float64), np.asarray(tgt["normals"], np.float64)
    dense = "dense_xyz" in tgt

    def kw(b: int) -> dict:
        out: dict[str, object] = {"tgt_dense": [tgt] * b} if dense else {}
        if "planarity" in src:  # invariant to the rigid augmentations
            out["src_planarity"] = np.repeat(np.asarray(src["planarity"])[None], b, 0)
        return out

    # 1. prediction on the original pair; Σ for the augmentations comes from it (never from GT).
    T_pred = predictor(src_xyz[None], tgt_xyz[None], src_n[None], tgt_n[None], **kw(1))[0]
    # 2. SRL (Eq. 11): point-to-plane residuals of the source moved by the predicted pose, against
    #    the whole target cloud where there is one (a sample of it would add sub-sampling misses).
    ref_xyz = np.asarray(tgt["dense_xyz"], np.float64) if dense else tgt_xyz
    ref_n = np.asarray(tgt["dense_normals"], np.float64) if dense else tgt_n
    srl = scene_reconstruction(point_to_plane_abs(src_xyz, ref_xyz, ref_n, T_pred), params.srl_max_residual_m)
    # 3. c augmentations of Q_{i+1} (Eq. 16), predicted in one batch, mapped back (Eq. 13).
    T_aug = sample_augmentations(T_pred, params.aug_scale, params.n_augmentations, rng)  # [c, 4, 4]
    R_aug = T_aug[:, :3, :3]
    src_aug = np.einsum("kij,nj->kni", R_aug, src_xyz) + T_aug[:, None, :3, 3]
    src_n_aug = np.einsum("kij,nj->kni", R_aug, src_n)
    c = len(T_aug)
    pred_aug = predictor(src_aug, np.repeat(tgt_xyz[None], c, 0), src_n_aug, np.repeat(tgt_n[None], c, 0), **kw(c))
    T_hat = unaugment(pred_aug, T_aug)
    # 4. PIL (Eq. 14-16), optionally relative to the augmentations' own spread.
    pil, var_r, var_t = prediction_inconsistency(T_hat)
    if params.pil_normalise == "augmentation":
        pil = normalised_inconsistency(var_r, var_t, augmentation_std(T_pred, params.aug_scale))
    return {
        "sequence_id": sequence_id,
        "pair_index": int(pair_index),
        "srl": srl,
        "pil": pil,
        "var_r": var_r,
        "var_t": var_t,
        "pred_t_m": float(np.linalg.norm(T_pred[:3, 3])),
    }


def model_predictor(model, device: str = "cpu") -> Predictor:
    """Wrap the odometry net as a numpy predictor."""
    from activelo_dist.model.infer import predict_pairs

    def predict(src, tgt, src_n, tgt_n, tgt_dense=None, src_planarity=None):
        return predict_pairs(model, src, tgt, src_n, tgt_n, tgt_dense, None, src_planarity)

    return predict


def expand_pairs(root: str, sequence_id: str, stride: int = 1, max_pairs: int = 0, point_columns: int = 4) -> list[dict]:
    """Pair rows of one sequence for scoring (no ground truth is read: the pool is unlabelled)."""
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.model.pairs import scan_pairs

    pairs = scan_pairs(KittiSequence(root, sequence_id, point_columns), stride, max_pairs)
    return [
        {"root": str(root), "sequence_id": str(sequence_id), "frame_i": i, "frame_j": j, "pair_index": k}
        for k, (i, j) in enumerate(pairs)
    ]


def reduce_pairs(rows: dict[str, np.ndarray], sequence_id: str) -> dict:
    """Per-sequence means of the pair statistics, summed in pair order (deterministic)."""
    n = len(rows.get("pair_index", []))
    out: dict = {"sequence_id": sequence_id, "n_pairs": n}
    order = np.argsort(rows["pair_index"], kind="stable") if n else np.zeros(0, int)
    for key in ("srl", "pil", "var_r", "var_t"):
        vals = np.asarray(rows.get(key, []), dtype=np.float64)[order]
        finite = vals[np.isfinite(vals)]
        out[key] = float(np.sum(finite) / len(finite)) if len(finite) else float("nan")
    return out


class PairScorer:
    """Scores batches of pair rows (root, sequence_id, frame_i, frame_j, pair_index).

    Built once per worker: loads the checkpoint and the preprocessed-scan cache.
    """

    def __init__(
        self,
        checkpoint: str | None,
        cache_root: str | None,
        preprocess: dict,
        params: dict,
        torch_threads: int = 1,
        point_columns: int = 4,
        predictor: Predictor | None = None,
    ):
        from activelo_dist.data.preprocess import PreprocessParams, ScanCache

        torch.set_num_threads(max(1, int(torch_threads)))
        self.params = ScoreParams(**params)
        self.cache = ScanCache(cache_root, PreprocessParams.from_dict(preprocess), point_columns)
        self.point_columns = point_columns
        if predictor is None:
            from activelo_dist.model.infer import load_checkpoint

            if checkpoint is None:
                raise ValueError("PairScorer needs a checkpoint or a predictor; got neither")
            model, _ = load_checkpoint(checkpoint)
            predictor = model_predictor(model)
        self.predictor = predictor

    def score_sequences(self, batch: dict[str, np.ndarray], stride: int = 1, max_pairs: int = 0) -> dict[str, np.ndarray]:
        """Catalog rows (root, sequence_id) -> one reduced row per sequence (streams its scans)."""
        out: dict[str, list] = {}
        for k in range(len(batch["sequence_id"])):
            pairs = expand_pairs(str(batch["root"][k]), str(batch["sequence_id"][k]), stride, max_pairs,
                                 self.point_columns)
            scored = self.score_pair_rows({key: np.asarray([p[key] for p in pairs]) for key in pairs[0]}) if pairs else {}
            row = reduce_pairs(scored, str(batch["sequence_id"][k]))
            for key, v in row.items():
                out.setdefault(key, []).append(v)
        return {k: np.asarray(v) for k, v in out.items()}

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self.score_pair_rows(batch)

    def score_pair_rows(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Pair rows (root, sequence_id, frame_i, frame_j, pair_index) -> one score row per pair."""
        from activelo_dist.model.infer import with_tree

        out: dict[str, list] = {}
        for k in range(len(batch["sequence_id"])):
            root, sid = str(batch["root"][k]), str(batch["sequence_id"][k])
            tgt = with_tree(self.cache.get(root, sid, int(batch["frame_i"][k])))
            src = self.cache.get(root, sid, int(batch["frame_j"][k]))
            row = score_pair(self.predictor, src, tgt, sid, int(batch["pair_index"][k]), self.params)
            for key, v in row.items():
                out.setdefault(key, []).append(v)
        return {k: np.asarray(v) for k, v in out.items()}


class SequenceScorer(PairScorer):
    """The callable class of the Ray Data scoring job: catalog rows in, per-sequence scores out.

    ``fault_dir``: fault-injection hook for the fault-tolerance tests. If the file
    ``<fault_dir>/kill_scorer_at_<sequence_id>`` exists when that sequence arrives, the actor
    removes it and kills its own process (SIGKILL), once.
    """

    def __init__(self, *args, stride: int = 1, max_pairs: int = 0, fault_dir: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.stride, self.max_pairs = stride, max_pairs
        self.fault_dir = fault_dir

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.fault_dir:
            _maybe_die(self.fault_dir, [str(s) for s in batch["sequence_id"]])
        return self.score_sequences(batch, self.stride, self.max_pairs)


def _maybe_die(fault_dir: str, sequence_ids: list[str]) -> None:
    import os
    import signal
    from pathlib import Path

    for sid in sequence_ids:
        trigger = Path(fault_dir) / f"kill_scorer_at_{sid}"
        try:
            trigger.unlink()
        except FileNotFoundError:
            continue
        logger.warning("fault injection: scoring actor %d dies at sequence %s", os.getpid(), sid)
        os.kill(os.getpid(), signal.SIGKILL)
