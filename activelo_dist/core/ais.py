"""Active Incremental Selection statistics (paper Eq. 11-17), pure numpy.

Frame convention (shared with the net): for a frame pair (i, j = i+1) the model is called with
source = Q_j and target = Q_i and predicts ``T_i_j`` (maps points of frame j into frame i; the
KITTI relative pose). The paper writes the same quantities with the inverse pose (Q_i moved into
Q_{i+1}); every formula below is the paper's, re-expressed in this convention.

``score_pairs`` is the whole of Eq. 11-16 for any ``predict(src, tgt) -> T`` (the net's batching
and scan caching live in its wrapper, ``model/scoring.py``); the functions before it are its steps.

Choices the paper leaves open, made explicit here:

* **SRL (Eq. 11).** The paper's sum of *signed* point-to-plane residuals cancels (points in front
  of and behind a plane sum to ~0). We use the mean *absolute* residual over the source points,
  in metres, so a pair's value does not depend on the number of points, each residual truncated
  at ``max_residual`` (0.5 m by default): a point with no counterpart in the other scan (a snow
  flake, a moving object, a region seen once) then costs a fixed penalty instead of an arbitrary
  nearest-neighbour distance, which otherwise dominates the mean on sparse, sub-sampled scans.
* **Σ of the augmentations (Eq. 15).** ``Σ = diag(α x, α y, α z, α φ, α θ, α ψ)`` with
  ``(x, y, z, φ, θ, ψ)`` the *model's predicted* relative pose of the pair (the selection never
  reads the ground truth of the unselected pool). We read α·|p_k| as the standard deviation of
  axis k (same units as the pose), floored at ``min_std`` so a near-zero axis (e.g. roll) still
  gets a perturbation the model must be consistent under.
* **Rotation variance (Eq. 14).** Mean rotation from the arithmetic mean of Euler angles, as in
  the paper, then the squared geodesic angle (radians²) to it.
* **Per-sequence score (Eq. 17)** lives in ``pipeline/strategies.eq17`` (one implementation for
  selection and the scores table): each term's mid-rank percentile, weighted by α, β.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from activelo_dist.core.se3 import (
    euler_to_rotation,
    make_se3,
    pose_to_vector,
    rotation_angle,
    rotation_to_euler,
)

# Floors for the augmentation standard deviations (m, rad): 2 cm and 0.1 degree.
MIN_STD = np.array([0.02, 0.02, 0.02, np.radians(0.1), np.radians(0.1), np.radians(0.1)])


def pair_seed(seed: int, round_idx: int, sequence_id: str, pair_index: int) -> np.random.Generator:
    """A generator seeded by (seed, round, sequence, pair): scores never depend on batch order or workers."""
    h = int.from_bytes(hashlib.sha256(str(sequence_id).encode()).digest()[:8], "little")
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(round_idx), h, int(pair_index)]))


def augmentation_std(T_pred: np.ndarray, scale: float, min_std: np.ndarray = MIN_STD) -> np.ndarray:
    """Per-axis std ``[6]`` from the predicted pose (Eq. 15: Σ = diag(α x, …, α ψ))."""
    if not 0.0 < scale < 1.0:
        raise ValueError(f"augmentation scale must lie in (0, 1), got {scale}")
    return np.maximum(scale * np.abs(pose_to_vector(T_pred)), min_std)


def sample_augmentations(
    T_pred: np.ndarray, scale: float, n: int, rng: np.random.Generator, min_std: np.ndarray = MIN_STD
) -> np.ndarray:
    """``n`` rigid augmentations ΔT_k ``[n, 4, 4]``, each axis independent and zero-mean (Eq. 15)."""
    std = augmentation_std(T_pred, scale, min_std)
    d = rng.normal(0.0, 1.0, size=(n, 6)) * std  # [n, 6] (Δx, Δy, Δz, Δφ, Δθ, Δψ)
    return make_se3(euler_to_rotation(d[:, 3:]), d[:, :3])


def augment_points(xyz: np.ndarray, T_aug: np.ndarray) -> np.ndarray:
    """``Q^k = ΔR^k Q + Δt^k`` for ``xyz [N, 3]`` and ``T_aug [c, 4, 4]``: ``[c, N, 3]``."""
    return rotate_vectors(xyz, T_aug) + T_aug[:, None, :3, 3]


def rotate_vectors(v: np.ndarray, T_aug: np.ndarray) -> np.ndarray:
    """``ΔR^k v`` for ``v [N, 3]`` and ``T_aug [c, 4, 4]`` (normals move with the rotation only): ``[c, N, 3]``."""
    return np.einsum("kij,nj->kni", T_aug[:, :3, :3], v)


def unaugment(T_pred_aug: np.ndarray, T_aug: np.ndarray) -> np.ndarray:
    """Map predictions on augmented pairs back to the original pair (Eq. 12).

    The source was moved by ΔT (x_j' = ΔT x_j) and the model predicts T_i_j' (x_i = T_i_j' x_j'),
    so the original pair's pose is ``T̂_i_j = T_i_j' ΔT``. (The paper's form ΔT⁻¹ f is the same
    statement in its inverse convention.) ``[..., 4, 4]``.
    """
    return np.asarray(T_pred_aug) @ np.asarray(T_aug)


def translation_variance(T_hat: np.ndarray) -> float:
    """Eq. 13: mean squared distance of the c translations to their mean (m²)."""
    t = np.asarray(T_hat)[:, :3, 3]
    return float(np.mean(np.sum((t - t.mean(axis=0)) ** 2, axis=1)))


def rotation_variance(T_hat: np.ndarray) -> float:
    """Eq. 14: mean squared geodesic angle (rad²) to the rotation of the mean Euler angles."""
    R = np.asarray(T_hat)[:, :3, :3]
    R_bar = euler_to_rotation(rotation_to_euler(R).mean(axis=0))
    ang = rotation_angle(R_bar.T[None] @ R)
    return float(np.mean(ang**2))


def prediction_inconsistency(T_hat: np.ndarray) -> tuple[float, float, float]:
    """Eq. 16: ``F_Incon = var(R̂) + var(t̂)``; returns (pil, var_r, var_t)."""
    var_r = rotation_variance(T_hat)
    var_t = translation_variance(T_hat)
    return var_r + var_t, var_r, var_t


def normalised_inconsistency(var_r: float, var_t: float, aug_std: np.ndarray) -> float:
    """PIL relative to the augmentations: ``var_r / Σ σ_rot² + var_t / Σ σ_t²`` (unit-free).

    With Σ proportional to the predicted motion (Eq. 15), the raw variances grow with the square
    of the speed whatever the model does, so on their own they rank fast sequences first. Divided
    by the variance of the augmentations themselves, 0 means perfectly consistent and ~1 per term
    means as inconsistent as a model that ignores its input (its predictions then move exactly
    with the augmentations): the measure of the model, not of the speed.
    """
    s = np.asarray(aug_std, dtype=np.float64)
    return float(var_r / max(np.sum(s[3:] ** 2), 1e-18) + var_t / max(np.sum(s[:3] ** 2), 1e-18))


def scene_reconstruction(abs_residuals: np.ndarray, max_residual: float = np.inf) -> float:
    """Eq. 11 as used here: mean absolute point-to-plane residual (m) of one pair, truncated."""
    r = np.asarray(abs_residuals, dtype=np.float64)
    r = r[np.isfinite(r)]
    return float(np.mean(np.minimum(np.abs(r), max_residual))) if len(r) else float("nan")


# predict(src, tgt) -> T_tgt_src [B, 4, 4]: the model's pose of B pairs, ``src[b]`` = Q_{i+1}, ``tgt[b]`` = Q_i
Predict = Callable[[Sequence[Any], Sequence[Any]], np.ndarray]


def score_pairs(
    predict: Predict,
    residuals: Callable[[Any, Any, np.ndarray], np.ndarray],
    src: Sequence[Any],
    tgt: Sequence[Any],
    rngs: Sequence[np.random.Generator],
    alpha: float,
    c: int,
    *,
    move: Callable[[Any, np.ndarray], Iterable[Any]] = augment_points,
    predict_augmented: Predict | None = None,
    max_residual: float = np.inf,
    normalise: bool = True,
) -> list[dict[str, float]]:
    """SRL (Eq. 11) and PIL (Eq. 12-16) of B frame pairs ``{Q_i = tgt[b], Q_{i+1} = src[b]}``.

    ``predict`` is any model of the pair (one call for the B originals, one for their B·c
    augmentations); ``residuals(src, tgt, T)`` the absolute point-to-plane residuals ``[N]`` of
    the source moved by ``T`` against the target; ``move(src, ΔT [c, 4, 4])`` the c moved copies
    of a source (``augment_points`` for a plain ``[N, 3]`` cloud); ``rngs[b]`` the pair's own
    generator (``pair_seed``). ``predict_augmented`` (default ``predict``) scores the augmented
    pairs; ``normalise`` divides the variances by the augmentations' own (``normalised_inconsistency``).
    """
    B = len(src)
    # f(Q_i, Q_{i+1}): the model's pose of each original pair; Σ comes from it, never from GT
    T = predict(src, tgt)  # [B, 4, 4]
    # Eq. 15: c augmentations per pair, (Δx, Δy, Δz, Δφ, Δθ, Δψ) ~ N(0, Σ), Σ = diag(α x, ..., α ψ)
    dT = np.stack([sample_augmentations(T[b], alpha, c, rngs[b]) for b in range(B)])  # [B, c, 4, 4]
    # Q^k_{i+1} = ΔR^k Q_{i+1} + Δt^k, each paired with the original Q_i: f(Q_i, Q^k_{i+1})
    src_aug = [q for b in range(B) for q in move(src[b], dT[b])]  # B·c scans, pair-major
    tgt_aug = [tgt[b] for b in range(B) for _ in range(c)]
    T_aug = np.asarray((predict_augmented or predict)(src_aug, tgt_aug)).reshape(B, c, 4, 4)
    rows = []
    for b in range(B):
        srl = scene_reconstruction(residuals(src[b], tgt[b], T[b]), max_residual)  # Eq. 11
        T_hat = unaugment(T_aug[b], dT[b])  # Eq. 12: R̂^k, t̂^k of the original pair  [c, 4, 4]
        pil, var_r, var_t = prediction_inconsistency(T_hat)  # Eq. 13 var(t̂), Eq. 14 var(R̂), Eq. 16
        if normalise:
            pil = normalised_inconsistency(var_r, var_t, augmentation_std(T[b], alpha))
        rows.append({"srl": srl, "pil": pil, "var_r": var_r, "var_t": var_t,
                     "pred_t_m": float(np.linalg.norm(T[b][:3, 3]))})
    return rows


# ---- the paper's cost formulas (Section "Model Training Efficiency") -------------------------------
def cost_full(n_total: int, epochs: int = 50) -> int:
    """L_full = Num(S_total) × 50."""
    return n_total * epochs


def cost_train(n_init: int, h: int, iters: int, epochs_init: int = 15, epochs_round: int = 5) -> int:
    """L_train = Num(S_init)·15 + Σ_{itr=1}^{iter+1} (Num(S_init) + h·itr)·5."""
    return n_init * epochs_init + sum((n_init + h * itr) * epochs_round for itr in range(1, iters + 2))


def cost_remain(n_total: int, n_init: int, h: int, iters: int) -> int:
    """L_remain = (N_total − N_init) + Σ_{itr=1}^{iter} (N_total − N_init − h·itr)."""
    return (n_total - n_init) + sum(n_total - n_init - h * itr for itr in range(1, iters + 1))
