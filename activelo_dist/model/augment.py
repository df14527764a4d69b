"""Training-time augmentation and starting poses (torch; no ground truth is read).

- ``augment_source``: a random rigid motion ``A`` (yaw about z, a small translation in x, y, z)
  applied to the source scan of every pair. The pair's true pose becomes ``T_i_j A^-1``; the loss
  is unsupervised, so nothing else changes (the ground truth, when present, is moved along for
  the logged pose error). kNN graphs are invariant to rigid motions and are reused.
- ``perturbed_init``: the net at evaluation starts from the previous pair's predicted motion
  (constant velocity), a pose close to the truth but not at it. Training imitates it without
  ground truth: a no-gradient pass of the net itself gives ``T0``; a small random perturbation of
  it is the starting pose of the training pass. Batches without it start from the identity, so
  the net learns to converge from both.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from activelo_dist.model.solver import se3_from_twist


def random_motions(rng: np.random.Generator, batch: int, yaw_deg: float, translation_m: float,
                   tilt_deg: float = 0.0) -> torch.Tensor:
    """``[B, 4, 4] float64``: yaw ~ U(-yaw_deg, yaw_deg), roll/pitch ~ N(0, tilt_deg), t ~ N(0, translation_m) per axis
    (z at a quarter of it)."""
    xi = np.zeros((batch, 6))
    xi[:, 2] = np.radians(rng.uniform(-yaw_deg, yaw_deg, batch))
    xi[:, :2] = np.radians(rng.normal(0.0, tilt_deg, (batch, 2))) if tilt_deg > 0 else 0.0
    xi[:, 3:5] = rng.normal(0.0, translation_m, (batch, 2))
    xi[:, 5] = rng.normal(0.0, translation_m / 4.0, batch)
    return se3_from_twist(torch.from_numpy(xi))


def augment_source(batch: dict, rng: np.random.Generator, yaw_deg: float, translation_m: float) -> dict:
    """Move every source scan by a random rigid motion ``A`` (in place on a shallow copy)."""
    if yaw_deg <= 0 and translation_m <= 0:
        return batch
    B = batch["src_xyz"].shape[0]
    A = random_motions(rng, B, yaw_deg, translation_m).to(batch["src_xyz"].device)
    R = A[:, :3, :3].float()
    out = dict(batch)
    out["src_xyz"] = batch["src_xyz"] @ R.transpose(1, 2) + A[:, None, :3, 3].float()
    out["src_normals"] = batch["src_normals"] @ R.transpose(1, 2)
    if batch.get("src_loss_xyz") is not None:  # the loss's points of the same scan move with it
        out["src_loss_xyz"] = batch["src_loss_xyz"] @ R.transpose(1, 2) + A[:, None, :3, 3].float()
    if batch.get("T_gt") is not None:  # x_i = T x_j = T A^-1 (A x_j)
        out["T_gt"] = batch["T_gt"] @ torch.linalg.inv(A.to(batch["T_gt"]))
    return out


def perturb(T: torch.Tensor, rng: np.random.Generator, sigma_m: float, sigma_deg: float) -> torch.Tensor:
    """``T [B, 4, 4]`` composed with a random small motion (N(0, sigma) per axis)."""
    B = T.shape[0]
    xi = np.concatenate([rng.normal(0.0, math.radians(sigma_deg), (B, 3)), rng.normal(0.0, sigma_m, (B, 3))], 1)
    return se3_from_twist(torch.from_numpy(xi)).to(T) @ T
