"""Where the training loss has its minimum for one frame pair: the ceiling of unsupervised training.

A net trained long enough on a loss predicts the pose that minimises it, not the true pose, so the
part of a model's error that training on a pair can remove is its distance to that minimiser.
``loss_minimiser`` starts at a given pose (the truth, for the oracle and
``benchmarks/science/loss_minimum.py``) and minimises the finest-level training loss over the pose:
Gauss-Newton (IRLS) on the loss's own terms (nearest target point, point-to-plane residual, Huber or
its redescending form, the correspondence gate, the planarity weights), re-linearised until the
step is below 1e-7 m / 1e-9 rad.
"""

from __future__ import annotations

import numpy as np

from activelo_dist.config import LossParams
from activelo_dist.core.se3 import transform_points


def irls_weights(r: np.ndarray, d: np.ndarray, delta: float, gate: float, tp: np.ndarray | None = None,
                 sp: np.ndarray | None = None, redescend: float = 0.0) -> np.ndarray:
    """The loss's IRLS weight of each term: Huber on the residual ``|r|``, zero beyond the gate (a
    constant there: no gradient) on the nearest-neighbour distance ``d``, the redescending factor
    (d/dH of ``s H / (s + H)`` = ``s^2 / (s + H)^2``, model/loss.robust_term) and the target / source
    planarity weights ``tp`` / ``sp`` (per term)."""
    import torch

    from activelo_dist.model.loss import huber

    a = np.abs(r)
    w = np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-12)) * (d <= gate)
    if redescend > 0:
        w = w * (redescend / (redescend + huber(torch.from_numpy(a), delta).numpy())) ** 2
    if tp is not None:
        w = w * tp
    if sp is not None:
        w = w * sp
    return w


def minimise(T: np.ndarray, src: np.ndarray, tree, tq: np.ndarray, tn: np.ndarray, tp: np.ndarray | None,
             delta: float, gate: float, iters: int = 50, sp: np.ndarray | None = None,
             redescend: float = 0.0) -> np.ndarray:
    """The pose near ``T`` that minimises the Huber point-to-plane loss of ``src`` against the target
    (``tree`` over ``tq``, normals ``tn``; ``tp``: the target points' planarity weights; ``sp``: the
    source points' own; ``redescend``: the loss's ``s * H / (s + H)`` of the Huber cost ``H``,
    model/loss.robust_term)."""
    import torch

    from activelo_dist.model.solver import solve_point_to_plane

    T = np.asarray(T, dtype=np.float64).copy()
    for _ in range(iters):
        p = transform_points(T, src)
        d, i = tree.query(p)
        r = ((p - tq[i]) * tn[i]).sum(1)
        w = irls_weights(r, d, delta, gate, None if tp is None else tp[i], sp, redescend)
        if not np.any(w > 0):
            break  # nothing within the gate: the loss is flat here
        p_t, q_t, n_t, w_t = (torch.from_numpy(a[None]) for a in (p, tq[i], tn[i], w))
        dT = solve_point_to_plane(p_t, q_t, n_t, w_t)[0].numpy()
        T = dT @ T
        if np.linalg.norm(dT[:3, 3]) < 1e-7 and np.abs(dT[:3, :3] - np.eye(3)).max() < 1e-9:
            break
    return T


def loss_minimiser(T0: np.ndarray, src: dict, tgt: dict, params: LossParams, iters: int = 50) -> np.ndarray:
    """The minimiser near ``T0`` (``T_tgt_src``) of the training loss as ``params`` configure it, for
    prepared scans (``data/preprocess.preprocess_scan`` with a dense cloud; ``tgt`` with its k-d tree
    ``"tree"``, ``model/pairs.with_tree``): the loss's source points are ``loss_source_points`` of
    the source's dense cloud (else its sample), each weighted by its planarity where
    ``source_planarity_weighted``."""
    from activelo_dist.model.pairs import strided

    n = int(params.loss_source_points)
    if n and "dense_xyz" in src:
        pts = strided(src["dense_xyz"], n).astype(np.float64)
        sp = strided(src["dense_planarity"], n).astype(np.float64) if params.source_planarity_weighted else None
    else:
        pts, sp = np.asarray(src["xyz"], dtype=np.float64), None
    tp = tgt["dense_planarity"].astype(np.float64) if params.planarity_weighted else None
    return minimise(T0, pts, tgt["tree"], tgt["dense_xyz"].astype(np.float64), tgt["dense_normals"].astype(np.float64),
                    tp, params.huber_delta_m, params.max_corr_dist_m, iters=iters, sp=sp,
                    redescend=params.redescend_scale_m)
