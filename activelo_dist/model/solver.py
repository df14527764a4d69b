"""Differentiable weighted point-to-plane pose solver (torch).

HPPLO-Net's hierarchical point-to-plane solver: given source points ``p_i`` (already warped by
the current estimate), their corresponding target points ``q_i`` with target normals ``n_i`` and
per-point weights ``w_i``, find the rigid motion ``T = [R | t]`` minimising

    E(T) = sum_i w_i * (n_i . (R p_i + t - q_i))^2                           (point-to-plane, Low 2004)

Linearising ``R ~ I + [omega]_x`` gives the residual
``r_i = n_i . (p_i - q_i) + (p_i x n_i) . omega + n_i . t``, so with ``J_i = [p_i x n_i, n_i]``
and ``b_i = n_i . (q_i - p_i)`` the update ``xi = (omega, t)`` solves the damped 6x6 system

    (J^T W J + lambda * diag(J^T W J)) xi = J^T W b                          (Marquardt damping)

and ``T = [exp(omega) | t]``. The points are first centred on their weighted centroid ``c`` (the
step is solved for ``p - c`` and mapped back), so the rotation block of ``J^T W J`` is not
inflated by the lever arm of the whole cloud, and the damping is scaled per unknown by its own
diagonal entry: a well-constrained direction is biased by a factor ``1 / (1 + lambda)`` at most
(``lambda = 1e-6`` by default: sub-micrometre at metres of motion), while a direction the
geometry does not constrain (a corridor's axis) gets a finite, near-zero step instead of a
division by zero. A damping proportional to ``mean(diag)`` (as in plain Levenberg) would be
dominated by the rotation entries (lever arms of tens of metres) and shrink every translation
step. Each step is finally capped to ``max_step_m`` / ``max_step_rad`` (scaled as a whole, so its
direction is kept) against wild updates from bad correspondences. Everything is batched (``[B, ...]``), differentiable (``linalg.solve``)
and done in float64, so gradients flow to the weights, the correspondences and the normals.
Several Gauss-Newton iterations re-linearise around the current estimate with the same
correspondences; on noiseless correspondences they converge to the exact motion.
"""

from __future__ import annotations

import torch

# Below this angle (rad) the Rodrigues coefficients use their Taylor series (no 0/0).
_SMALL_ANGLE = 1e-3


def skew(v: torch.Tensor) -> torch.Tensor:
    """``[..., 3] -> [..., 3, 3]`` cross-product matrix."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues: axis-angle ``[..., 3] -> R [..., 3, 3]`` (an exact rotation for any input)."""
    theta2 = (omega * omega).sum(-1)[..., None, None]
    small = theta2 < _SMALL_ANGLE**2
    # Keep the unused branch finite so its gradient is not NaN.
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(theta2_safe)
    A = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    B = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / theta2_safe)
    K = skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand_as(K)
    return eye + A * K + B * (K @ K)


def se3_from_twist(xi: torch.Tensor) -> torch.Tensor:
    """``(omega, t) [B, 6] -> [B, 4, 4]`` with ``R = exp(omega)`` (the linearised model's motion)."""
    B = xi.shape[0]
    T = torch.zeros(B, 4, 4, dtype=xi.dtype, device=xi.device)
    T[:, :3, :3] = so3_exp(xi[:, :3])
    T[:, :3, 3] = xi[:, 3:]
    T[:, 3, 3] = 1.0
    return T


def transform(T: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
    """Apply ``T [B, 4, 4]`` to ``xyz [B, N, 3]`` (computed in the dtype of ``xyz``)."""
    R = T[:, :3, :3].to(xyz.dtype)
    t = T[:, :3, 3].to(xyz.dtype)
    return xyz @ R.transpose(1, 2) + t[:, None, :]


def rotate(T: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate direction vectors ``v [B, N, 3]`` by the rotation part of ``T``."""
    return v @ T[:, :3, :3].to(v.dtype).transpose(1, 2)


def identity(batch: int, dtype=torch.float64, device=None) -> torch.Tensor:
    return torch.eye(4, dtype=dtype, device=device).expand(batch, 4, 4).clone()


def point_to_plane_step(
    src: torch.Tensor,
    tgt: torch.Tensor,
    normals: torch.Tensor,
    weights: torch.Tensor | None = None,
    damping: float = 1e-6,
    max_step_m: float = 5.0,
    max_step_rad: float = 0.5,
) -> torch.Tensor:
    """One damped Gauss-Newton step. ``src, tgt, normals [B, n, 3]``, ``weights [B, n]`` -> ``dT [B, 4, 4]``
    such that ``dT @ src`` is closer to ``tgt`` along ``normals``."""
    p = src.double()
    q = tgt.double()
    n = normals.double()
    w = torch.ones(p.shape[:2], dtype=p.dtype, device=p.device) if weights is None else weights.double()
    # Centre on the weighted centroid c (a constant: no gradient needed through it).
    with torch.no_grad():
        c = (w[..., None] * p).sum(1) / w.sum(1).clamp_min(1e-12)[:, None]  # [B, 3]
    pc = p - c[:, None]
    qc = q - c[:, None]
    J = torch.cat([torch.cross(pc, n, dim=-1), n], dim=-1)  # [B, n, 6]  d r / d (omega, t)
    b = ((qc - pc) * n).sum(-1)  # [B, n]  n . (q - p)
    Jw = J * w[..., None]
    A = Jw.transpose(1, 2) @ J  # [B, 6, 6]  J^T W J
    g = (Jw * b[..., None]).sum(1)  # [B, 6]     J^T W b
    diag = torch.diagonal(A, dim1=-2, dim2=-1)  # [B, 6]
    # Marquardt damping on each unknown's own scale, plus a tiny absolute floor (all-zero weights).
    floor = 1e-9 * (1.0 + diag.detach().amax(-1, keepdim=True))
    A = A + torch.diag_embed(max(float(damping), 0.0) * diag + floor)
    xi = torch.linalg.solve(A, g[..., None])[..., 0]  # [B, 6] in centred coordinates
    # Cap the step (whole-vector scaling keeps its direction).
    with torch.no_grad():
        s_rot = (xi[:, :3].norm(dim=-1) / max_step_rad).clamp_min(1.0)
        s_tr = (xi[:, 3:].norm(dim=-1) / max_step_m).clamp_min(1.0)
        s = torch.maximum(s_rot, s_tr)[:, None]
    xi = xi / s
    dTc = se3_from_twist(xi)  # motion of the centred points
    # Back to the original frame: dT = Tr(c) dTc Tr(-c)  ->  R = Rc, t = tc + c - Rc c
    R = dTc[:, :3, :3]
    t = dTc[:, :3, 3] + c - (R @ c[..., None])[..., 0]
    dT = torch.zeros_like(dTc)
    dT[:, :3, :3] = R
    dT[:, :3, 3] = t
    dT[:, 3, 3] = 1.0
    return dT


def solve_point_to_plane(
    src: torch.Tensor,
    tgt: torch.Tensor,
    normals: torch.Tensor,
    weights: torch.Tensor | None = None,
    damping: float = 1e-6,
    iterations: int = 1,
) -> torch.Tensor:
    """Weighted point-to-plane alignment with fixed correspondences ``src[i] <-> tgt[i]``.

    ``-> T [B, 4, 4] float64`` mapping ``src`` onto ``tgt`` (composition of ``iterations`` steps).
    """
    T = identity(src.shape[0], device=src.device)
    p = src
    for _ in range(max(1, int(iterations))):
        dT = point_to_plane_step(p, tgt, normals, weights, damping)
        T = dT @ T
        p = transform(dT, p)
    return T
