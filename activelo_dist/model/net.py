"""HPPLO-Net-style hierarchical unsupervised LiDAR odometry network (pure PyTorch, CPU and CUDA).

Reads top to bottom like the backbone of the paper (HPPLO-Net, Zhou et al. 2023):

1. **Point pyramid.** Level ``l`` (0 = coarsest) keeps ``n_l = N * level_ratio^(L-1-l)`` points
   by an even stride over the input order. Preprocessed scans come in a seeded random order
   (``data/preprocess.py``), so a stride is a random subsample without any extra cost.
2. **Local features.** Two edge layers per level on the kNN graph of that level
   (``torch.cdist`` + ``topk``): ``h_i = max_j relu(G(x_j, p_j) + C(x_i, -p_i))`` then a point-wise
   MLP (translation invariant; coarse levels see larger neighbourhoods because they are sparser).
3. **Soft correspondence (flow) per level.** The source, warped by the pose so far, looks up its
   ``corr_knn`` nearest target points; a cost volume of feature similarity and geometry
   (offset, distance, normal agreement, point-to-plane offset) gives softmax weights, hence a soft
   target point ``q_i``, its normal ``n_i`` and the flow ``q_i - p_i``.
4. **Per-point weights** ``w_i = sigmoid(MLP(...))`` (uncertainty x rigidity/inlier mask).
5. **Weighted point-to-plane solve** (``model/solver.py``): a damped 6x6 Gauss-Newton step gives the
   level's motion ``dT_l``; the pose is composed coarse to fine ``T_l = dT_l @ T_{l-1}`` and the
   source is warped by it before the next, finer level.

Convention (everyone relies on it): ``net(src_xyz, tgt_xyz, src_normals, tgt_normals)`` with
``src`` = the later frame ``j = i+1`` and ``tgt`` = the earlier frame ``i``; ``out["T"]`` is
``T_tgt_src = T_i_j = inv(T_world_i) @ T_world_j`` ([B, 4, 4] float64), which maps source points into
the target frame and integrates as ``T_world_j = T_world_i @ T``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

from activelo_dist.model.solver import identity, rotate, solve_point_to_plane, transform


@dataclass
class NetParams:
    """Plain arguments of ``OdometryNet`` (the ModelConfig fields; stored in checkpoints)."""

    levels: int = 3
    feature_dim: int = 16
    knn: int = 8
    corr_knn: int = 8
    level_ratio: float = 0.5
    min_level_points: int = 32
    damping: float = 1e-3
    solver_iterations: int = 1
    normal_knn: int = 12
    # Initial softness of the geometric correspondence term per level (m), coarse -> fine.
    sigma_coarse_m: float = 2.0
    sigma_fine_m: float = 0.5

    @classmethod
    def from_dict(cls, d: dict) -> NetParams:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def model_params(model_cfg) -> NetParams:
    """Factory: ModelConfig (pydantic section) -> plain ``NetParams``."""
    return NetParams.from_dict(model_cfg.model_dump())


def build_model(model_cfg) -> OdometryNet:
    return OdometryNet(**asdict(model_params(model_cfg)))


# ---------------------------------------------------------------------------------------------
# neighbourhoods
# ---------------------------------------------------------------------------------------------
def knn_indices(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` nearest ``ref`` points of each query. ``[B,n,3],[B,m,3] -> [B,n,k]``."""
    k = min(k, ref.shape[1])
    with torch.no_grad():
        d = torch.cdist(query, ref)  # [B, n, m]
        return d.topk(k, dim=-1, largest=False, sorted=False).indices


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x [B, m, C]``, ``idx [B, n, k]`` -> ``[B, n, k, C]`` (batched row gather)."""
    B, m, C = x.shape
    offs = (torch.arange(B, device=x.device) * m).view(B, 1, 1)
    return x.reshape(B * m, C)[(idx + offs).reshape(-1)].reshape(*idx.shape, C)


@torch.no_grad()
def estimate_normals(xyz: torch.Tensor, k: int = 12) -> torch.Tensor:
    """PCA normals of ``xyz [B, N, 3]`` oriented towards the sensor at the origin (fallback when
    the caller gives none; preprocessing normally provides open3d normals)."""
    nb = gather_points(xyz, knn_indices(xyz, xyz, k))  # [B, N, k, 3]
    c = nb - nb.mean(2, keepdim=True)
    cov = c.transpose(-1, -2) @ c  # [B, N, 3, 3]
    _, evecs = torch.linalg.eigh(cov.double())
    n = evecs[..., :, 0].to(xyz.dtype)  # smallest eigenvalue
    flip = (n * xyz).sum(-1, keepdim=True) > 0  # towards the origin: n . (0 - p) > 0
    return torch.where(flip, -n, n)


def level_sizes(n_points: int, levels: int, ratio: float, min_points: int) -> list[int]:
    """Points per level, coarse -> fine; the finest level keeps all ``n_points``."""
    sizes = [max(min(min_points, n_points), int(round(n_points * ratio ** (levels - 1 - l)))) for l in range(levels)]
    return [min(s, n_points) for s in sizes]


def stride_index(n_points: int, n_level: int, device) -> torch.Tensor:
    return torch.div(torch.arange(n_level, device=device) * n_points, n_level, rounding_mode="floor")


# ---------------------------------------------------------------------------------------------
# layers
# ---------------------------------------------------------------------------------------------
class EdgeLayer(nn.Module):
    """``h_i = MLP(max_j relu(G x_j + P p_j + C x_i - P p_i)) (+ skip)`` over a fixed kNN graph."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.nb = nn.Linear(in_dim, out_dim)  # neighbour term G
        self.ct = nn.Linear(in_dim, out_dim, bias=False)  # centre term C
        self.pos = nn.Linear(3, out_dim, bias=False)  # relative position P (p_j - p_i)
        self.out = nn.Sequential(nn.Linear(out_dim, out_dim), nn.ReLU(), nn.Linear(out_dim, out_dim))
        self.skip = nn.Linear(in_dim, out_dim, bias=False) if in_dim != out_dim else nn.Identity()

    def forward(self, x: torch.Tensor, xyz: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        P = self.pos(xyz)  # [B, n, F]
        G = self.nb(x) + P
        C = self.ct(x) - P
        h = torch.relu(gather_points(G, idx) + C[:, :, None, :]).amax(2)  # [B, n, F]
        return torch.relu(self.out(h) + self.skip(x))


class LevelEncoder(nn.Module):
    def __init__(self, feature_dim: int):
        super().__init__()
        self.e1 = EdgeLayer(3, feature_dim)
        self.e2 = EdgeLayer(feature_dim, feature_dim)

    def forward(self, xyz: torch.Tensor, normals: torch.Tensor, k: int) -> torch.Tensor:
        idx = knn_indices(xyz, xyz, k)
        return self.e2(self.e1(normals, xyz, idx), xyz, idx)


class Correspondence(nn.Module):
    """Soft correspondence over the ``k`` nearest target points, and the per-point weight."""

    GEO = 6  # offset (3), distance, normal agreement, point-to-plane offset

    def __init__(self, feature_dim: int, sigma_m: float):
        super().__init__()
        self.q = nn.Linear(feature_dim, feature_dim, bias=False)
        self.k = nn.Linear(feature_dim, feature_dim, bias=False)
        self.geo = nn.Sequential(nn.Linear(self.GEO, 16), nn.ReLU(), nn.Linear(16, 1))
        self.log_sigma = nn.Parameter(torch.tensor(math.log(sigma_m)))
        self.weight_mlp = nn.Sequential(nn.Linear(2 * feature_dim + 3, feature_dim), nn.ReLU(), nn.Linear(feature_dim, 1))
        self.scale = 1.0 / math.sqrt(feature_dim)

    def forward(self, p_src, n_src, f_src, p_tgt, n_tgt, f_tgt, k: int):
        """``p_src`` is the source warped by the current pose; ``n_src`` rotated likewise."""
        idx = knn_indices(p_src, p_tgt, k)  # [B, n, k]
        q_nb = gather_points(p_tgt, idx)  # [B, n, k, 3]
        n_nb = gather_points(n_tgt, idx)
        key = gather_points(self.k(f_tgt), idx)  # [B, n, k, F]
        d = q_nb - p_src[:, :, None, :]  # flow candidates
        dist2 = (d * d).sum(-1)  # [B, n, k]
        geo = torch.cat(
            [
                d,
                torch.sqrt(dist2 + 1e-9)[..., None],
                (n_nb * n_src[:, :, None, :]).sum(-1, keepdim=True),
                (n_nb * d).sum(-1, keepdim=True),
            ],
            dim=-1,
        )
        sigma2 = torch.exp(2.0 * self.log_sigma)
        logits = (
            (self.q(f_src)[:, :, None, :] * key).sum(-1) * self.scale  # feature similarity
            + self.geo(geo)[..., 0]
            - dist2 / (2.0 * sigma2)  # geometric prior
        )
        a = torch.softmax(logits, dim=-1)  # [B, n, k]
        q_hat = (a[..., None] * q_nb).sum(2)  # soft target point [B, n, 3]
        n_hat = (a[..., None] * n_nb).sum(2)
        n_hat = n_hat / (n_hat.norm(dim=-1, keepdim=True) + 1e-6)
        ctx = (a[..., None] * key).sum(2)  # [B, n, F]
        plane = ((q_hat - p_src) * n_hat).sum(-1, keepdim=True).abs()
        w = torch.sigmoid(
            self.weight_mlp(
                torch.cat([f_src, ctx, plane, a.amax(-1, keepdim=True), (n_src * n_hat).sum(-1, keepdim=True)], dim=-1)
            )
        )[..., 0]  # [B, n]
        return q_hat, n_hat, w


# ---------------------------------------------------------------------------------------------
# the network
# ---------------------------------------------------------------------------------------------
class OdometryNet(nn.Module):
    def __init__(
        self,
        levels: int = 3,
        feature_dim: int = 16,
        knn: int = 8,
        corr_knn: int = 8,
        level_ratio: float = 0.5,
        min_level_points: int = 32,
        damping: float = 1e-3,
        solver_iterations: int = 1,
        normal_knn: int = 12,
        sigma_coarse_m: float = 2.0,
        sigma_fine_m: float = 0.5,
    ):
        super().__init__()
        self.params = NetParams(
            levels=levels,
            feature_dim=feature_dim,
            knn=knn,
            corr_knn=corr_knn,
            level_ratio=level_ratio,
            min_level_points=min_level_points,
            damping=damping,
            solver_iterations=solver_iterations,
            normal_knn=normal_knn,
            sigma_coarse_m=sigma_coarse_m,
            sigma_fine_m=sigma_fine_m,
        )
        self.encoders = nn.ModuleList([LevelEncoder(feature_dim) for _ in range(levels)])
        sig = [
            sigma_coarse_m * (sigma_fine_m / sigma_coarse_m) ** (l / max(1, levels - 1)) if levels > 1 else sigma_fine_m
            for l in range(levels)
        ]
        self.corr = nn.ModuleList([Correspondence(feature_dim, s) for s in sig])

    def forward(
        self,
        src_xyz: torch.Tensor,
        tgt_xyz: torch.Tensor,
        src_normals: torch.Tensor | None = None,
        tgt_normals: torch.Tensor | None = None,
    ) -> dict:
        p = self.params
        if src_xyz.dim() == 2:
            src_xyz, tgt_xyz = src_xyz[None], tgt_xyz[None]
            src_normals = None if src_normals is None else src_normals[None]
            tgt_normals = None if tgt_normals is None else tgt_normals[None]
        src_xyz = src_xyz.float()
        tgt_xyz = tgt_xyz.float()
        if src_normals is None:
            src_normals = estimate_normals(src_xyz, p.normal_knn)
        if tgt_normals is None:
            tgt_normals = estimate_normals(tgt_xyz, p.normal_knn)
        src_normals = src_normals.float()
        tgt_normals = tgt_normals.float()
        B, N, _ = src_xyz.shape
        M = tgt_xyz.shape[1]
        dev = src_xyz.device

        # 1. point pyramid (coarse -> fine), 2. features for source and target in one batch
        sizes_src = level_sizes(N, p.levels, p.level_ratio, p.min_level_points)
        sizes_tgt = level_sizes(M, p.levels, p.level_ratio, p.min_level_points)
        T = identity(B, device=dev)  # T_tgt_src so far, float64
        levels, weights, src_levels = [], [], []
        for l in range(p.levels):
            i_s = stride_index(N, sizes_src[l], dev)
            i_t = stride_index(M, sizes_tgt[l], dev)
            ps, ns = src_xyz[:, i_s], src_normals[:, i_s]
            pt, nt = tgt_xyz[:, i_t], tgt_normals[:, i_t]
            if sizes_src[l] == sizes_tgt[l]:
                f = self.encoders[l](torch.cat([ps, pt]), torch.cat([ns, nt]), p.knn)
                fs, ft = f[:B], f[B:]
            else:
                fs = self.encoders[l](ps, ns, p.knn)
                ft = self.encoders[l](pt, nt, p.knn)
            # 3.-4. warp the source by the pose so far, soft correspondences and weights
            ps_w = transform(T, ps)
            ns_w = rotate(T, ns)
            q_hat, n_hat, w = self.corr[l](ps_w, ns_w, fs, pt, nt, ft, p.corr_knn)
            # 5. weighted point-to-plane solve, compose coarse to fine
            dT = solve_point_to_plane(ps_w, q_hat, n_hat, w, p.damping, p.solver_iterations)
            T = dT @ T
            levels.append(T)
            weights.append(w)
            src_levels.append(ps)
        return {
            "T": T,
            "levels": levels,
            "weights": weights,
            "src_levels": src_levels,
            "src_normals": src_normals,
            "tgt_normals": tgt_normals,
        }
