"""HPPLO-Net-style hierarchical unsupervised LiDAR odometry network (pure PyTorch, CPU and CUDA).

Reads top to bottom like the backbone of the paper (HPPLO-Net, Zhou et al. 2023):

1. **Point pyramid.** Level ``l`` (0 = coarsest) keeps ``n_l = N * level_ratio^(L-1-l)`` points
   by an even stride over the input order. Preprocessed scans come in a seeded random order
   (``data/preprocess.py``), so a stride is a random subsample without any extra cost.
2. **Local features.** Edge layers on the kNN graph of the coarsest level
   (``h_i = MLP(max_j relu(G x_j + P p_j + C x_i - P p_i))``, translation invariant; the sparse
   coarse level sees wide neighbourhoods), propagated to finer levels from each point's nearest
   coarser point (one more edge layer, or a point-wise MLP on the densest levels). The kNN graphs
   depend on one cloud only: a data loader computes them once per scan (``pyramid_graphs``).
3. **Soft correspondence (flow) per level.** The source, warped by the pose so far, looks up its
   ``corr_knn`` nearest target points; a cost volume of feature similarity and geometry
   (offset, distance, normal agreement, point-to-plane offset) gives softmax weights, hence a soft
   target point ``q_i``, its normal ``n_i`` and the flow ``q_i - p_i``.
4. **Per-point weights** ``w_i = sigmoid(MLP(...))`` (uncertainty x rigidity/inlier mask).
5. **Weighted point-to-plane solve** (``model/solver.py``): a damped 6x6 Gauss-Newton step gives the
   level's motion ``dT_l``; the pose is composed coarse to fine ``T_l = dT_l @ T_{l-1}`` and the
   source is warped by it before the next, finer level (``refine_steps`` extra passes repeat the
   finest level with re-found neighbours).
6. **Dense refinement.** ``dense_iterations`` weight-shared iterations at the finest level against
   the *whole* voxelised target scan (``tgt_dense_xyz``, not the target's sample): each iteration
   re-associates every source point with its nearest dense target point (k-d tree on CPU, blocked
   distances on an accelerator; no gradient through the indices), the learned per-point weight
   (``DenseWeight``: source features, residual, distance, normal agreement) times a distance gate
   weighs the point-to-plane solve. Two independent samples of two scans share no points, so a
   sample-to-sample objective has its minimum away from the truth; sample-to-dense does not.

An initial pose ``T_init`` (e.g. the previous pair's motion: constant velocity) warps the source
before the first level; the default is the identity.

Convention (everyone relies on it): ``net(src_xyz, tgt_xyz, src_normals, tgt_normals)`` with
``src`` = the later frame ``j = i+1`` and ``tgt`` = the earlier frame ``i``; ``out["T"]`` is
``T_tgt_src = T_i_j = inv(T_world_i) @ T_world_j`` ([B, 4, 4] float64), which maps source points into
the target frame and integrates as ``T_world_j = T_world_i @ T``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from activelo_dist.config import NetParams
from activelo_dist.model.loss import build_trees, nearest_neighbours
from activelo_dist.model.solver import identity, rotate, solve_point_to_plane, transform

if TYPE_CHECKING:  # annotation only: this layer takes plain parameters, the config stays in the caller
    from activelo_dist.config import ModelConfig


def model_params(model_cfg: ModelConfig) -> NetParams:
    """Factory: the net's settings (``NetParams``) of the ``model`` config section."""
    return NetParams.of(model_cfg)


def build_model(model_cfg: ModelConfig) -> OdometryNet:
    return OdometryNet(**model_params(model_cfg).model_dump())


# Query x reference sizes up to which a dense distance matrix is used on CPU.
_DENSE_KNN_MAX = 64 * 64

# ---------------------------------------------------------------------------------------------
# neighbourhoods
# ---------------------------------------------------------------------------------------------
def knn_indices(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` nearest ``ref`` points of each query. ``[B,n,3],[B,m,3] -> [B,n,k]``.

    On CPU a k-d tree (scipy) per batch element is 2-4x faster than a dense distance matrix and
    ``topk``; on an accelerator the dense path stays on the device.
    """
    k = min(k, ref.shape[1])
    with torch.no_grad():
        if query.device.type == "cpu" and ref.shape[1] * query.shape[1] > _DENSE_KNN_MAX:
            return knn_indices_kdtree(query, ref, k)
        d = torch.cdist(query, ref)  # [B, n, m]
        return d.topk(k, dim=-1, largest=False, sorted=False).indices


def knn_indices_kdtree(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    q = query.detach().cpu().numpy()
    r = ref.detach().cpu().numpy()
    out = np.empty(q.shape[:2] + (k,), dtype=np.int64)
    for b in range(q.shape[0]):
        idx = cKDTree(r[b]).query(q[b], k)[1]
        out[b] = idx.reshape(q.shape[1], k)
    return torch.from_numpy(out)


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x [B, m, C]``, ``idx [B, ...]`` -> ``[B, ..., C]`` (batched row gather, ``index_select``)."""
    B, m, C = x.shape
    offs = (torch.arange(B, device=x.device) * m).view((B,) + (1,) * (idx.dim() - 1))
    return torch.index_select(x.reshape(B * m, C), 0, (idx + offs).reshape(-1)).reshape(*idx.shape, C)


def neighbour_max(x: torch.Tensor, idx_kn: torch.Tensor) -> torch.Tensor:
    """Channel-wise max of ``x [B, m, C]`` over each point's neighbours ``idx_kn [B, k, n]`` -> ``[B, n, C]``.

    The arg-max is found without autograd and the winners are gathered once, so the backward
    pass is a scatter of ``[B, n, C]`` instead of a mask over ``[B, k, n, C]``. Without a gradient
    to route (inference) the max itself is the answer: the same values, a third of the work.
    """
    if not (torch.is_grad_enabled() and x.requires_grad):
        return gather_points(x, idx_kn).amax(1)
    with torch.no_grad():
        nb = gather_points(x, idx_kn)  # [B, k, n, C]
        best = nb.amax(1, keepdim=True)  # reductions over the outer dim vectorise; argmax does not
        src = torch.where(nb == best, idx_kn[..., None].to(x.dtype), -1.0).amax(1).long()  # [B, n, C]
    return torch.gather(x, 1, src)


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
    sizes = [max(min(min_points, n_points), int(round(n_points * ratio ** (levels - 1 - i)))) for i in range(levels)]
    return [min(s, n_points) for s in sizes]


def stride_index(n_points: int, n_level: int, device) -> torch.Tensor:
    """Even stride over the input order: ``floor(i * N / n)`` for ``i < n``."""
    return torch.div(torch.arange(n_level, device=device) * n_points, n_level, rounding_mode="floor")


def stride_index_np(n_points: int, n_level: int) -> np.ndarray:
    return (np.arange(n_level, dtype=np.int64) * n_points) // n_level


# ---------------------------------------------------------------------------------------------
# pyramid graphs (depend only on one cloud: computable once per scan, off the training path)
# ---------------------------------------------------------------------------------------------
def pyramid_graphs(xyz: np.ndarray, params: NetParams) -> dict[str, list[np.ndarray]]:
    """Neighbourhood graphs of one cloud ``xyz [N, 3]`` for every pyramid level (numpy, k-d tree).

    ``knn[l]``: ``[k, n_l]`` indices (within level ``l``) of each level-``l`` point's ``knn`` nearest
    level-``l`` points (itself included); ``up[l]`` (``l >= 1``): ``[n_l]`` index of each level-``l``
    point's nearest level-``l-1`` point (``up[0]`` is empty). The same as the net computes itself
    when it is given no graphs; a data loader can compute them once per scan and reuse them.
    """
    xyz = np.asarray(xyz, dtype=np.float32)
    N = len(xyz)
    sizes = level_sizes(N, params.levels, params.level_ratio, params.min_level_points)
    knn, up = [], []
    prev_tree = None
    for n in sizes:
        pts = xyz[stride_index_np(N, n)]
        tree = cKDTree(pts)
        k = min(params.knn, n)
        idx = tree.query(pts, k)[1].reshape(n, k)
        knn.append(np.ascontiguousarray(idx.T.astype(np.int32)))  # [k, n]
        up.append(np.zeros(0, np.int32) if prev_tree is None else prev_tree.query(pts, 1)[1].astype(np.int32))
        prev_tree = tree
    return {"knn": knn, "up": up}


def collate_graphs(graphs: list[dict], device=None) -> dict[str, list[torch.Tensor]]:
    """Stack per-cloud ``pyramid_graphs`` into batched long tensors (``knn[l] [B,k,n_l]``, ``up[l] [B,n_l]``)."""
    L = len(graphs[0]["knn"])
    out: dict[str, list[torch.Tensor]] = {"knn": [], "up": []}
    for lvl in range(L):
        out["knn"].append(torch.from_numpy(np.stack([g["knn"][lvl] for g in graphs]).astype(np.int64)).to(device))
        out["up"].append(torch.from_numpy(np.stack([g["up"][lvl] for g in graphs]).astype(np.int64)).to(device))
    return out


@torch.no_grad()
def pyramid_graphs_torch(xyz: torch.Tensor, params: NetParams) -> dict[str, list[torch.Tensor]]:
    """``pyramid_graphs`` for a batch ``[B, N, 3]`` on its own device."""
    B, N, _ = xyz.shape
    sizes = level_sizes(N, params.levels, params.level_ratio, params.min_level_points)
    out: dict[str, list[torch.Tensor]] = {"knn": [], "up": []}
    prev = None
    for n in sizes:
        pts = xyz[:, stride_index(N, n, xyz.device)]
        out["knn"].append(knn_indices(pts, pts, params.knn).transpose(1, 2).contiguous())
        out["up"].append(
            torch.zeros(B, 0, dtype=torch.long, device=xyz.device) if prev is None else knn_indices(pts, prev, 1)[..., 0]
        )
        prev = pts
    return out


def scan_graphs(xyz: np.ndarray, params: NetParams) -> dict[str, list[torch.Tensor]]:
    """The pyramid graphs of one cloud ``xyz [N, 3]`` exactly as the net builds them for it in a batch
    (``pyramid_graphs_torch`` on a batch of one): for a caller that feeds the same cloud, or a rigid
    motion of it (which keeps every distance), to several forward passes.

    The same searches as ``knn_indices`` makes (a k-d tree above ``_DENSE_KNN_MAX``, the dense
    distances below), with each level's tree built once: its own kNN and the next finer level's
    nearest-parent query both use it (``pyramid_graphs_torch`` builds it twice).
    """
    pts_all = np.asarray(xyz, dtype=np.float32)
    N = len(pts_all)
    out: dict[str, list[torch.Tensor]] = {"knn": [], "up": []}
    prev = prev_tree = None
    for n in level_sizes(N, params.levels, params.level_ratio, params.min_level_points):
        pts = pts_all[stride_index_np(N, n)]
        k = min(params.knn, n)
        tree = cKDTree(pts) if n * n > _DENSE_KNN_MAX else None
        if tree is not None:
            knn = torch.from_numpy(tree.query(pts, k)[1].reshape(1, n, k).astype(np.int64))
        else:
            knn = knn_indices(torch.from_numpy(pts)[None], torch.from_numpy(pts)[None], k)
        out["knn"].append(knn.transpose(1, 2).contiguous())
        if prev is None:
            up = torch.zeros(1, 0, dtype=torch.long)
        elif prev_tree is not None and n * len(prev) > _DENSE_KNN_MAX:
            up = torch.from_numpy(prev_tree.query(pts, 1)[1].reshape(1, n).astype(np.int64))
        else:
            up = knn_indices(torch.from_numpy(pts)[None], torch.from_numpy(prev)[None], 1)[..., 0]
        out["up"].append(up)
        prev, prev_tree = pts, tree
    return out


def stack_graphs(graphs: list[dict], reps: int = 1) -> dict[str, list[torch.Tensor]]:
    """``scan_graphs`` of several clouds as one batch, each repeated ``reps`` times (cloud-major)."""
    return {key: [torch.cat([g[key][lv] for g in graphs for _ in range(reps)]) for lv in range(len(graphs[0][key]))]
            for key in ("knn", "up")}


def _cat_graphs(a: dict, b: dict) -> dict:
    return {key: [torch.cat([x, y]) for x, y in zip(a[key], b[key], strict=True)] for key in a}


# ---------------------------------------------------------------------------------------------
# layers
# ---------------------------------------------------------------------------------------------
class EdgeLayer(nn.Module):
    """``h_i = MLP(max_j relu(G x_j + P p_j + C x_i - P p_i)) (+ skip)`` over a fixed kNN graph.

    Since ``relu`` is monotone and the centre term does not depend on ``j``,
    ``max_j relu(G_j + C_i) = relu(max_j G_j + C_i)``: only a channel-wise neighbour max of the
    per-point ``G`` is needed (``neighbour_max``), never a ``[B, n, k, F]`` activation.
    """

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.nb = nn.Linear(in_dim + 3, out_dim)  # neighbour term G x_j + P p_j
        self.ct = nn.Linear(in_dim, out_dim, bias=False)  # centre term C x_i (minus P p_i below)
        self.out = nn.Sequential(nn.Linear(out_dim, out_dim), nn.ReLU(), nn.Linear(out_dim, out_dim))
        self.skip = nn.Linear(in_dim, out_dim, bias=False) if in_dim != out_dim else nn.Identity()

    def forward(self, x: torch.Tensor, xyz: torch.Tensor, idx_kn: torch.Tensor) -> torch.Tensor:
        G = self.nb(torch.cat([x, xyz], dim=-1))  # [B, n, F]
        C = self.ct(x) - xyz @ self.nb.weight[:, -3:].t()  # relative position p_j - p_i
        h = torch.relu(neighbour_max(G, idx_kn) + C)  # [B, n, F]
        return torch.relu(self.out(h) + self.skip(x))


class PointLayer(nn.Module):
    """Point-wise feature propagation: ``MLP([normal, parent feature, p - parent point])``."""

    def __init__(self, feature_dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(6 + feature_dim, feature_dim), nn.ReLU(), nn.Linear(feature_dim, feature_dim))

    def forward(self, x: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.mlp(torch.cat([x, offset], -1)))


class PyramidEncoder(nn.Module):
    """Features at every level, coarse -> fine.

    The coarsest level runs ``coarse_layers`` edge layers on its (sparse, wide) kNN graph. Each
    finer level starts from the feature of its nearest coarser point (feature propagation); the
    next ``edge_levels - 1`` levels add one edge layer on their own kNN graph, the remaining
    (densest, most expensive) levels only a point-wise layer.
    """

    def __init__(self, levels: int, feature_dim: int, coarse_layers: int, edge_levels: int):
        super().__init__()
        dims = [3] + [feature_dim] * coarse_layers
        self.coarse = nn.ModuleList([EdgeLayer(dims[i], dims[i + 1]) for i in range(coarse_layers)])
        self.edge_levels = edge_levels
        self.fine = nn.ModuleList(
            [EdgeLayer(3 + feature_dim, feature_dim) if i < edge_levels else PointLayer(feature_dim) for i in range(1, levels)]
        )

    def forward(self, xyz_levels, normal_levels, graphs) -> list[torch.Tensor]:
        feats = []
        f = normal_levels[0]
        for layer in self.coarse:
            f = layer(f, xyz_levels[0], graphs["knn"][0])
        feats.append(f)
        for lv in range(1, len(xyz_levels)):
            up = graphs["up"][lv]  # [B, n_l] nearest level-(lv-1) point
            parent = torch.gather(f, 1, up[..., None].expand(-1, -1, f.shape[-1]))  # [B, n_l, F]
            x = torch.cat([normal_levels[lv], parent], -1)
            layer = self.fine[lv - 1]
            if isinstance(layer, EdgeLayer):
                f = layer(x, xyz_levels[lv], graphs["knn"][lv])
            else:
                parent_xyz = torch.gather(xyz_levels[lv - 1], 1, up[..., None].expand(-1, -1, 3))
                f = layer(x, xyz_levels[lv] - parent_xyz)
            feats.append(f)
        return feats


class Correspondence(nn.Module):
    """Soft correspondence over the ``k`` nearest target points, and the per-point weight."""

    GEO = 6  # offset (3), distance, normal agreement, point-to-plane offset

    def __init__(self, feature_dim: int, sigma_m: float):
        super().__init__()
        self.q = nn.Linear(feature_dim, feature_dim, bias=False)
        self.k = nn.Linear(feature_dim, feature_dim, bias=False)
        self.geo = nn.Sequential(nn.Linear(self.GEO, 8), nn.ReLU(), nn.Linear(8, 1))
        self.log_sigma = nn.Parameter(torch.tensor(math.log(sigma_m)))
        self.weight_mlp = nn.Sequential(nn.Linear(feature_dim + 5, feature_dim), nn.ReLU(), nn.Linear(feature_dim, 1))
        self.scale = 1.0 / math.sqrt(feature_dim)

    def forward(self, p_src, n_src, f_src, p_tgt, n_tgt, f_tgt, k: int):
        """``p_src`` is the source warped by the current pose; ``n_src`` rotated likewise.

        Layout ``[B, k, n, C]`` (neighbours outermost): reductions over ``k`` are contiguous.
        """
        idx = knn_indices(p_src, p_tgt, k).transpose(1, 2).contiguous()  # [B, k, n]
        with torch.no_grad():  # target points and normals are inputs: no gradient to route
            nb = gather_points(torch.cat([p_tgt, n_tgt], dim=-1), idx)  # [B, k, n, 6]
        q_nb, n_nb = nb[..., :3], nb[..., 3:]
        d = q_nb - p_src[:, None]  # flow candidates [B, k, n, 3]
        dist2 = (d * d).sum(-1)  # [B, k, n]
        geo = torch.cat(
            [
                d,
                torch.sqrt(dist2 + 1e-9)[..., None],
                (n_nb * n_src[:, None]).sum(-1, keepdim=True),
                (n_nb * d).sum(-1, keepdim=True),
            ],
            dim=-1,
        )
        sigma2 = torch.exp(2.0 * self.log_sigma)
        # Feature similarity at the neighbours (a dense [n, m] matmul is slower on CPU, both ways).
        key = gather_points(self.k(f_tgt), idx)  # [B, k, n, F]
        sim = (key * (self.q(f_src) * self.scale)[:, None]).sum(-1)  # [B, k, n]
        logits = sim + self.geo(geo)[..., 0] - dist2 / (2.0 * sigma2)  # cost volume
        a = torch.softmax(logits, dim=1)  # [B, k, n]
        q_hat = (a[..., None] * q_nb).sum(1)  # soft target point [B, n, 3]
        n_hat = (a[..., None] * n_nb).sum(1)
        n_hat = n_hat / (n_hat.norm(dim=-1, keepdim=True) + 1e-6)
        plane = ((q_hat - p_src) * n_hat).sum(-1, keepdim=True).abs()
        flow = (q_hat - p_src).norm(dim=-1, keepdim=True)
        entropy = -(a * torch.log(a + 1e-9)).sum(1)[..., None]
        w_in = torch.cat([f_src, plane, flow, a.amax(1)[..., None], entropy, (n_src * n_hat).sum(-1, keepdim=True)], -1)
        w = torch.sigmoid(self.weight_mlp(w_in))[..., 0]  # [B, n] uncertainty x rigidity weight
        return q_hat, n_hat, w


def _small(dT: torch.Tensor, tol_m: float, tol_rad: float) -> torch.Tensor:
    """``[B]`` bool: the update ``dT [B, 4, 4]`` is below ``tol_m`` in translation and ``tol_rad`` in angle."""
    c = ((torch.diagonal(dT[:, :3, :3], dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0).clamp(-1.0, 1.0)
    return (dT[:, :3, 3].norm(dim=-1) < tol_m) & (torch.arccos(c) < tol_rad)


def _dense_neighbours(query, ref, trees, moved, idx, dist, max_dist=None):
    """``nearest_neighbours`` of the rows that ``moved``; the other rows keep ``idx``/``dist`` of their
    last query (same pose, same k-d tree: the same answer). Without trees (an accelerator) every
    row is queried. ``max_dist``: as ``nearest_neighbours``."""
    if idx is None or trees is None or bool(moved.all()):
        return nearest_neighbours(query, ref, trees, max_dist)
    rows = torch.nonzero(moved).flatten()
    if len(rows) == 0:
        return idx, dist
    sel = rows.tolist()
    i_m, d_m = nearest_neighbours(query[rows], ref[rows], [trees[b] for b in sel], max_dist)
    idx, dist = idx.clone(), dist.clone()
    idx[rows], dist[rows] = i_m, d_m
    return idx, dist


class DenseWeight(nn.Module):
    """Per-point weight of a dense (hard nearest-neighbour) correspondence, shared by every iteration.

    Inputs: the source point's finest-level feature, the point-to-plane residual, the distance to
    the neighbour, the agreement of source and target normals, the range of the point, the
    planarity of the source point's and of the target point's neighbourhoods (preprocessing: ~1
    on a surface, ~0 on a single ring or an isolated echo such as a snow flake) and the
    iteration's progress ``k / K``. ``-> w [B, n]`` in (0, 1).
    """

    IN = 7

    def __init__(self, feature_dim: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(feature_dim + self.IN, feature_dim), nn.ReLU(), nn.Linear(feature_dim, 1))

    def forward(self, f_src, p_src, n_src, q, n_q, plan_src, plan_q, progress: float) -> torch.Tensor:
        d = q - p_src
        plane = (d * n_q).sum(-1, keepdim=True).abs()
        dist = d.norm(dim=-1, keepdim=True)
        agree = (n_src * n_q).sum(-1, keepdim=True)
        rng = p_src.norm(dim=-1, keepdim=True) / 50.0
        prog = torch.full_like(plane, float(progress))
        x = torch.cat([f_src, plane * 10.0, dist * 2.0, agree, rng, plan_src[..., None], plan_q[..., None], prog],
                      -1)  # [B, n, F + 7]
        return torch.sigmoid(self.mlp(x))[..., 0]


# ---------------------------------------------------------------------------------------------
# the network
# ---------------------------------------------------------------------------------------------
class OdometryNet(nn.Module):
    def __init__(self, **kwargs):
        super().__init__()
        self.params = p = NetParams(**kwargs)
        self.encoder = PyramidEncoder(p.levels, p.feature_dim, p.coarse_layers, p.edge_levels)
        L = p.levels
        sig = [p.sigma_coarse_m * (p.sigma_fine_m / p.sigma_coarse_m) ** (i / max(1, L - 1)) for i in range(L)]
        # Correspondence + solve steps: the coarsest level 1 + coarse_steps times, every finer level
        # once, the finest refine_steps more times.
        self.step_levels = [0] * p.coarse_steps + list(range(L)) + [L - 1] * p.refine_steps
        self.corr = nn.ModuleList([Correspondence(p.feature_dim, sig[lv]) for lv in self.step_levels])
        self.dense = DenseWeight(p.feature_dim) if p.dense_iterations > 0 else None

    def config(self) -> dict:
        return self.params.model_dump()

    def forward(
        self,
        src_xyz: torch.Tensor,
        tgt_xyz: torch.Tensor,
        src_normals: torch.Tensor | None = None,
        tgt_normals: torch.Tensor | None = None,
        src_graphs: dict | None = None,
        tgt_graphs: dict | None = None,
        tgt_dense_xyz: torch.Tensor | None = None,
        tgt_dense_normals: torch.Tensor | None = None,
        tgt_trees: list | None = None,
        T_init: torch.Tensor | None = None,
        src_planarity: torch.Tensor | None = None,
        tgt_dense_planarity: torch.Tensor | None = None,
        prune_far: bool = False,
        dense_iterations: int | None = None,
    ) -> dict:
        """``src`` = later frame j, ``tgt`` = earlier frame i (``[B, N, 3]`` or ``[N, 3]``).

        ``out["T"] [B, 4, 4] float64`` = ``T_tgt_src``; ``out["levels"]`` the cumulative pose after each
        level and dense iteration (coarse -> fine, last = ``T``); ``weights``/``src_levels`` per level
        for the loss. Graphs (``pyramid_graphs`` + ``collate_graphs``) are optional; without them they
        are built here. ``tgt_dense_xyz/normals [B, M, 3]``: the dense target (default: the target
        sample itself); ``tgt_trees``: k-d trees of it (CPU; built here when absent); ``T_init
        [B, 4, 4]``: the starting pose (default identity); ``src_planarity [B, N]`` /
        ``tgt_dense_planarity [B, M]``: neighbourhood planarity from preprocessing (default 1).
        ``prune_far`` (inference, for callers that use the pose only): the dense iterations' k-d tree
        searches stop at the gate ``dense_max_corr_m``. A point beyond it contributes nothing to the
        solve either way, so ``T`` is the same bit for bit, ~20 % fewer search steps; only the final
        ``weights`` of such points differ (computed against another target point).
        """
        p = self.params
        if src_xyz.dim() == 2:
            src_xyz, tgt_xyz = src_xyz[None], tgt_xyz[None]
            src_normals = None if src_normals is None else src_normals[None]
            tgt_normals = None if tgt_normals is None else tgt_normals[None]
            tgt_dense_xyz = None if tgt_dense_xyz is None else tgt_dense_xyz[None]
            tgt_dense_normals = None if tgt_dense_normals is None else tgt_dense_normals[None]
            src_planarity = None if src_planarity is None else src_planarity[None]
            tgt_dense_planarity = None if tgt_dense_planarity is None else tgt_dense_planarity[None]
            T_init = None if T_init is None or T_init.dim() == 3 else T_init[None]
        src_xyz = src_xyz.float()
        tgt_xyz = tgt_xyz.float()
        src_normals = estimate_normals(src_xyz, p.normal_knn) if src_normals is None else src_normals.float()
        tgt_normals = estimate_normals(tgt_xyz, p.normal_knn) if tgt_normals is None else tgt_normals.float()
        B, N, _ = src_xyz.shape
        M = tgt_xyz.shape[1]
        dev = src_xyz.device

        # 1. point pyramid (coarse -> fine, strided), 2. features of source and target
        i_s = [stride_index(N, n, dev) for n in level_sizes(N, p.levels, p.level_ratio, p.min_level_points)]
        i_t = [stride_index(M, n, dev) for n in level_sizes(M, p.levels, p.level_ratio, p.min_level_points)]
        ps = [src_xyz[:, i] for i in i_s]
        ns = [src_normals[:, i] for i in i_s]
        pt = [tgt_xyz[:, i] for i in i_t]
        nt = [tgt_normals[:, i] for i in i_t]
        src_graphs = pyramid_graphs_torch(src_xyz, p) if src_graphs is None else src_graphs
        tgt_graphs = pyramid_graphs_torch(tgt_xyz, p) if tgt_graphs is None else tgt_graphs
        if N == M:  # one encoder pass over source and target together
            f = self.encoder(
                [torch.cat(x) for x in zip(ps, pt, strict=True)], [torch.cat(x) for x in zip(ns, nt, strict=True)], _cat_graphs(src_graphs, tgt_graphs)
            )
            fs, ft = [x[:B] for x in f], [x[B:] for x in f]
        else:
            fs, ft = self.encoder(ps, ns, src_graphs), self.encoder(pt, nt, tgt_graphs)

        T = identity(B, device=dev) if T_init is None else T_init.to(dev).double()  # T_tgt_src so far
        levels, weights = [], []
        src_used = []
        for step, lv in enumerate(self.step_levels):
            # 3.-4. warp the source by the pose so far; soft correspondences and weights
            ps_w = transform(T, ps[lv])
            ns_w = rotate(T, ns[lv])
            q_hat, n_hat, w = self.corr[step](ps_w, ns_w, fs[lv], pt[lv], nt[lv], ft[lv], p.corr_knn)
            # 5. weighted point-to-plane solve; compose coarse to fine: T_l = dT_l @ T_{l-1}
            dT = solve_point_to_plane(ps_w, q_hat, n_hat, w, p.damping, p.solver_iterations)
            T = dT @ T
            levels.append(T)
            weights.append(w)
            src_used.append(ps[lv])

        # 6. dense refinement: hard nearest neighbours in the whole target, learned weights (shared)
        if tgt_dense_xyz is None:
            tgt_dense_xyz, tgt_dense_normals = tgt_xyz, tgt_normals
            tgt_dense_planarity = None
        else:
            tgt_dense_xyz = tgt_dense_xyz.float()
            tgt_dense_normals = estimate_normals(tgt_dense_xyz, p.normal_knn) if tgt_dense_normals is None else tgt_dense_normals.float()
        if tgt_trees is None and dev.type == "cpu":
            tgt_trees = build_trees(tgt_dense_xyz)
        K = p.dense_iterations if self.dense is not None else 0
        if dense_iterations is not None:  # a caller's cap (AIS: PIL of the learned stages alone)
            K = min(K, max(int(dense_iterations), 0))
        p_fine, n_fine, f_fine = ps[-1], ns[-1], fs[-1]
        ones = torch.ones(B, p_fine.shape[1], dtype=p_fine.dtype, device=dev)
        plan_src = ones if src_planarity is None else src_planarity.float()[:, i_s[-1]]
        plan_tgt = None if tgt_dense_planarity is None else tgt_dense_planarity.float()
        active = torch.ones(B, dtype=torch.bool, device=dev)
        # rows whose pose changed since their last nearest-neighbour query (inference: a pair that
        # stopped keeps its pose, hence its neighbours, which are then reused instead of re-found)
        moved = active
        idx = dist = None
        # the search bound: just above the gate, so that every distance the float32 gate would pass
        # (``dist <= dense_max_corr_m``) is still found
        bound = p.dense_max_corr_m * (1.0 + 1e-6) if prune_far and not self.training else None
        for it in range(K):
            ps_w = transform(T, p_fine)
            ns_w = rotate(T, n_fine)
            idx, dist = _dense_neighbours(ps_w.detach(), tgt_dense_xyz, tgt_trees, moved, idx, dist, bound)
            q = gather_points(tgt_dense_xyz, idx)  # [B, n, 3]
            n_q = gather_points(tgt_dense_normals, idx)
            plan_q = ones if plan_tgt is None else torch.gather(plan_tgt, 1, idx)
            w = self.dense(f_fine, ps_w, ns_w, q, n_q, plan_src, plan_q, it / max(1, K))
            # learned weight x the target's planarity (a ring or a lone echo defines no plane) x gate
            w_solve = w * plan_q * (dist <= p.dense_max_corr_m).to(w.dtype)
            dT = solve_point_to_plane(ps_w, q, n_q, w_solve, p.damping, 1)
            if not self.training:
                # at inference a pair stops once its update is below the tolerance (as ICP stops);
                # per pair, so a result never depends on the batch it came in
                dT = torch.where(active[:, None, None], dT, torch.eye(4, dtype=dT.dtype, device=dev))
                moved = active  # a stopped pair's update is the identity: its pose stays as it is
                active = active & ~_small(dT, p.dense_tol_m, p.dense_tol_rad)
            T = dT @ T
            if not self.training and not bool(active.any()):
                break
        if K:  # the refined pose is the finest "level" the loss sees
            levels.append(T)
            weights.append(w)
            src_used.append(p_fine)
        return {
            "T": T,
            "levels": levels,
            "weights": weights,
            "src_levels": src_used,
            "src_normals": src_normals,
            "tgt_normals": tgt_normals,
            "tgt_dense_xyz": tgt_dense_xyz,
            "tgt_dense_normals": tgt_dense_normals,
            "tgt_trees": tgt_trees,
            "tgt_dense_planarity": plan_tgt,
        }
