"""Unsupervised point-to-plane loss (and an optional supervised pose loss for debugging).

For a predicted ``T_tgt_src`` the source point ``p`` moves to ``T p``; its nearest target point
``q`` (hard nearest neighbour, no gradient through the search) with target normal ``n`` gives the
residual

    r = | (T p - q) . n |                                   (paper Eq. 11, per point)

The training loss is a robust (Huber, trimmed beyond ``max_corr_dist_m``) mean of these residuals
at every pyramid level, each level's cumulative pose applied to the same points of the whole
source scan (``loss_source_points``, else that level's own sample), weighted coarse-to-fine
(finest 1, each coarser level ``level_decay`` times the next finer). Each residual counts with the
planarity of its target point (``planarity_weighted``): where the target defines no plane (a ring
of sparse returns, an edge, falling snow) its normal is noise, and unweighted such terms move the
loss's minimum away from the true pose, far enough (0.013 m / 0.058° on the benchmark pool's clear
pairs, docs/model.md) that a net trained long enough to reach it gets worse.
The per-point weights of the net enter only through the solver, never the loss, so they cannot
collapse to zero to cheat it and need no regulariser.

``point_to_plane_terms`` gives the exact per-point quantity the AIS scorer (SRL) reuses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial import cKDTree

from activelo_dist.config import LossParams
from activelo_dist.model.solver import transform

if TYPE_CHECKING:  # annotation only: the factory takes the section, the functions its LossParams
    from activelo_dist.config import TrainConfig

# Reference clouds up to this size are searched by dense distances, larger ones by a k-d tree (CPU).
TREE_MIN_POINTS = 64

# Largest distance-matrix block (rows x target points) built at once; bounds memory at 8192 points.
_NN_BLOCK = 1 << 22


def loss_params(train_cfg: TrainConfig) -> LossParams:
    """Factory: the loss's settings (``LossParams``) of the ``train`` config section."""
    return LossParams.of(train_cfg)


def build_trees(ref: torch.Tensor) -> list | None:
    """k-d trees of ``ref [B, m, 3]`` on CPU (reused across pyramid levels); ``None`` on a GPU."""
    if ref.device.type != "cpu" or ref.shape[1] <= TREE_MIN_POINTS:
        return None
    r = ref.detach().float().numpy()
    return [cKDTree(r[b]) for b in range(r.shape[0])]


@torch.no_grad()
def nearest_neighbours(query: torch.Tensor, ref: torch.Tensor, trees: list | None = None, max_dist: float | None = None):
    """Nearest ``ref`` point of each query point. ``[B,n,3],[B,m,3] -> (idx [B,n], dist [B,n])``.

    k-d trees on CPU (``trees`` from ``build_trees`` or built here); blocked dense distances on a GPU.
    ``max_dist`` (k-d trees only; a caller that gates its matches anyway): a point with no ``ref``
    point within it gets ``dist = inf`` and ``idx = 0`` instead of its true neighbour, and the
    search skips the rest of the tree for it (~20 % faster); every other point's answer is the same.
    """
    B, n, _ = query.shape
    m = ref.shape[1]
    if trees is None and query.device.type == "cpu" and m > TREE_MIN_POINTS:
        trees = build_trees(ref)
    if trees is not None:
        q = query.detach().float().cpu().numpy()
        dist = np.empty((B, n), dtype=np.float32)
        idx = np.empty((B, n), dtype=np.int64)
        bound = np.inf if max_dist is None else float(max_dist)
        for b in range(B):
            dist[b], idx[b] = trees[b].query(q[b], 1, distance_upper_bound=bound)
        if max_dist is not None:
            idx[~np.isfinite(dist)] = 0  # "none within the bound" comes back as index len(ref)
        return torch.from_numpy(idx).to(query.device), torch.from_numpy(dist).to(query.device)
    rows = max(1, _NN_BLOCK // max(1, m * B))
    idx_blocks: list[torch.Tensor] = []
    dist_blocks: list[torch.Tensor] = []
    for s in range(0, n, rows):
        d = torch.cdist(query[:, s : s + rows], ref)  # [B, rows, m]
        v, i = d.min(-1)
        idx_blocks.append(i)
        dist_blocks.append(v)
    return torch.cat(idx_blocks, 1), torch.cat(dist_blocks, 1)


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x [B, m, C]``, ``idx [B, n]`` -> ``[B, n, C]``."""
    return torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1]))


def point_to_plane_terms(src_xyz, tgt_xyz, tgt_normals, T, trees=None, return_index: bool = False):
    """``(|residual| [B,N], nearest-neighbour distance [B,N])`` of ``T @ src`` against the target
    (and the nearest target point's index ``[B,N]`` with ``return_index``)."""
    p = transform(T, src_xyz.float())  # [B, N, 3]
    idx, dist = nearest_neighbours(p.detach(), tgt_xyz.float(), trees)
    q = _gather(tgt_xyz.float(), idx)
    n = _gather(tgt_normals.float(), idx)
    r = ((p - q) * n).sum(-1).abs()  # Eq. 11 per point
    return (r, dist, idx) if return_index else (r, dist)


def huber(r: torch.Tensor, delta: float) -> torch.Tensor:
    a = r.abs()
    return torch.where(a <= delta, 0.5 * a * a / delta, a - 0.5 * delta)


def robust_term(r: torch.Tensor, delta: float, redescend_m: float = 0.0) -> torch.Tensor:
    """One residual's cost: ``H = Huber(r, delta)``, or ``s * H / (s + H)`` when ``redescend_m = s > 0``.

    The second is monotone, equals ``H`` for ``H << s`` and saturates at ``s``: its pull on the pose,
    ``H' * s^2 / (s + H)^2``, fades like ``1 / r^2`` beyond ~``s`` instead of staying constant."""
    h = huber(r, delta)
    if redescend_m > 0:
        h = redescend_m * h / (redescend_m + h)
    return h


def pose_error(T: torch.Tensor, T_gt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(translation error m [B], rotation error rad [B])`` of ``T`` against ``T_gt``."""
    T = T.double()
    T_gt = T_gt.double()
    dt = (T[:, :3, 3] - T_gt[:, :3, 3]).norm(dim=-1)
    R = T_gt[:, :3, :3].transpose(1, 2) @ T[:, :3, :3]
    c = ((torch.diagonal(R, dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    return dt, torch.arccos(c)


def supervised_pose_error(T: torch.Tensor, T_gt: torch.Tensor) -> torch.Tensor:
    """The supervised pose term: mean over pairs of ``|t - t_gt|`` plus mean of ``|R - R_gt|_F``
    (``T``, ``T_gt`` ``[B, 4, 4]``; the training loss's ``supervised_weight`` term, and the val error
    the ``oracle_gain`` gradient descends, ``model/oracle.py``)."""
    T_gt = T_gt.to(T)
    return (T[:, :3, 3] - T_gt[:, :3, 3]).norm(dim=-1).mean() + (T[:, :3, :3] - T_gt[:, :3, :3]).flatten(1).norm(dim=-1).mean()


def odometry_loss(out: dict, tgt_xyz: torch.Tensor, params: LossParams, T_gt: torch.Tensor | None = None,
                  src_loss_xyz: torch.Tensor | None = None, src_loss_planarity: torch.Tensor | None = None):
    """Total loss (scalar tensor) and detached statistics (floats) for logging.

    The residuals are taken against the dense target the net refined against (``out["tgt_dense_xyz"]``,
    the whole voxel cloud) when it has one, else against ``tgt_xyz``; at ``src_loss_xyz [B, n, 3]``
    (points of the whole source scan, ``PairLoader(loss_points=…)``) when given, else at each level's
    own source points. ``params.planarity_weighted``: each point's term is weighted by the planarity
    of its nearest target point (``out["tgt_dense_planarity"]``, where the target has one), a weighted
    mean per pair. ``params.source_planarity_weighted``: at the ``src_loss_xyz`` each term also
    counts with the planarity of its source point (``src_loss_planarity [B, n]``; an error without
    it); the levels' own samples (no ``src_loss_xyz``) keep the target weights only.
    """
    src_plan = None
    if params.source_planarity_weighted and src_loss_xyz is not None:
        if src_loss_planarity is None or src_loss_planarity.shape != src_loss_xyz.shape[:2]:
            raise ValueError("train.source_planarity_weighted: the loss's source points came without their "
                             "planarity (src_loss_planarity [B, n]); scans prepared without a dense planarity?")
        src_plan = src_loss_planarity.float().detach()
    if out.get("tgt_dense_xyz") is not None:
        tgt_xyz, tgt_normals, trees = out["tgt_dense_xyz"], out["tgt_dense_normals"], out.get("tgt_trees")
        tgt_plan = out.get("tgt_dense_planarity") if params.planarity_weighted else None
    else:
        tgt_normals, trees, tgt_plan = out["tgt_normals"], None, None
    if trees is None:
        trees = build_trees(tgt_xyz)
    L = len(out["levels"])
    total = torch.zeros((), dtype=torch.float32, device=tgt_xyz.device)
    cap = robust_term(torch.tensor(params.max_corr_dist_m), params.huber_delta_m, params.redescend_scale_m)
    stats: dict[str, float] = {}
    for lvl, (T_l, src_l) in enumerate(zip(out["levels"], out["src_levels"], strict=True)):
        pts = src_l if src_loss_xyz is None else src_loss_xyz
        r, dist, idx = point_to_plane_terms(pts, tgt_xyz, tgt_normals, T_l, trees, return_index=True)
        # Trimmed Huber (or its redescending form): points without a target within max_corr_dist cost a constant.
        h = torch.where(dist <= params.max_corr_dist_m, robust_term(r, params.huber_delta_m, params.redescend_scale_m),
                        cap.to(r))
        if tgt_plan is None and src_plan is None:
            lvl_loss = h.mean()
        else:  # the nearest target point's planarity (no gradient: it only says how much a term counts)
            w = torch.ones_like(h) if tgt_plan is None else torch.gather(tgt_plan.float(), 1, idx).detach()
            if src_plan is not None:
                w = w * src_plan
            lvl_loss = ((w * h).sum(1) / w.sum(1).clamp_min(1e-6)).mean()
        lam = params.level_decay ** (L - 1 - lvl)
        total = total + lam * lvl_loss
        stats[f"loss_l{lvl}"] = float(lvl_loss.detach())
    stats["p2p"] = stats[f"loss_l{L - 1}"]
    if T_gt is not None:
        T_gt = T_gt.to(out["T"].device)
        if params.supervised_weight > 0:
            T = out["T"]
            sup = supervised_pose_error(T, T_gt)
            total = total + params.supervised_weight * sup.float()
            stats["supervised"] = float(sup.detach())
        dt, dr = pose_error(out["T"].detach(), T_gt)
        stats["t_err_m"] = float(dt.mean())
        stats["r_err_deg"] = float(torch.rad2deg(dr).mean())
    stats["weight_mean"] = float(out["weights"][-1].detach().mean())
    stats["loss"] = float(total.detach())
    return total, stats
