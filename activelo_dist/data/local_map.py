"""A voxel-hashed local map of past registered scans (as KISS-ICP's ``VoxelHashMap``), pure numpy.

The map holds points in the world frame with their normals and planarity (from each scan's
preprocessing, rotated into the world). Every point belongs to the voxel ``floor(p / voxel_size_m)``;
a voxel keeps at most ``max_points_per_voxel`` points, the oldest first (a new point lands only in
a voxel that is not full, as KISS-ICP's ``AddPoints``). ``remove_far(origin)`` drops every point
farther than ``max_distance_m`` from the current sensor position (KISS-ICP's ``RemovePointsFarFromLocation``),
so the map stays local and bounded. ``add`` only takes points within ``max_range_m`` of the scan's
own sensor (0 = no range limit).

Adding is vectorised and costs the new points only: the map keeps its occupied voxels (sorted keys)
with their point counts; a new point is kept when the voxel's count plus its rank among the scan's
points in that voxel is below the cap. ``add(..., describe=f)`` asks ``f(kept indices)`` for the
normals and planarity of the kept points only (a full map keeps few of a scan's points: their
normals are all that must be computed, see ``prepare_scan``).

Nearest-neighbour search (``nearest``, world frame) needs no k-d tree of the whole map per scan:
``search="incremental"`` keeps a tree of the map as it was at the last rebuild plus a small tree of
the points added since, and rebuilds the big one only when the added points exceed
``rebuild_fraction`` of it; points pruned in between (all farther than ``max_distance_m`` from the
sensor) leave that tree at its next rebuild. ``search="rebuild"`` builds one tree of the whole map
whenever the map changed (the exact map; the cost of the first version).
"""

from __future__ import annotations

import numpy as np

from activelo_dist.errors import ConfigError, DataError

SEARCH_MODES = ("incremental", "rebuild")

# Voxel indices are packed in 21 bits each (±2^20 voxels: ±1000 km at 1 m voxels).
_BITS = 21
_OFF = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def voxel_keys(xyz: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """``[M, 3] -> [M] int64``: one integer per voxel ``floor(p / voxel_size_m)``."""
    v = np.floor(np.asarray(xyz, dtype=np.float64) / voxel_size_m).astype(np.int64) + _OFF
    v &= _MASK
    return (v[:, 0] << (2 * _BITS)) | (v[:, 1] << _BITS) | v[:, 2]


class VoxelMap:
    """Points ``xyz [M, 3]`` (world), ``normals [M, 3]``, ``planarity [M]`` (float32), at most
    ``max_points_per_voxel`` per voxel of ``voxel_size_m``."""

    def __init__(self, voxel_size_m: float = 1.0, max_points_per_voxel: int = 20, max_distance_m: float = 60.0,
                 max_range_m: float = 0.0, search: str = "incremental", rebuild_fraction: float = 0.25):
        if voxel_size_m <= 0 or max_points_per_voxel < 1 or max_distance_m <= 0 or max_range_m < 0:
            raise ConfigError(f"local map: voxel_size_m ({voxel_size_m}) and max_distance_m ({max_distance_m}) must be "
                              f"> 0, max_points_per_voxel ({max_points_per_voxel}) >= 1, max_range_m ({max_range_m}) >= 0")
        if search not in SEARCH_MODES or rebuild_fraction <= 0:
            raise ConfigError(f"local map: search must be one of {SEARCH_MODES} (got {search!r}) and rebuild_fraction "
                              f"> 0 (got {rebuild_fraction})")
        self.search = search
        self.rebuild_fraction = float(rebuild_fraction)
        self.rebuilds = 0
        self.voxel_size_m = float(voxel_size_m)
        self.max_points_per_voxel = int(max_points_per_voxel)
        self.max_distance_m = float(max_distance_m)
        self.max_range_m = float(max_range_m)
        self.clear()

    def clear(self) -> None:
        self.xyz = np.zeros((0, 3), np.float32)
        self.normals = np.zeros((0, 3), np.float32)
        self.planarity = np.zeros(0, np.float32)
        self.keys = np.zeros(0, np.int64)
        self._vk = np.zeros(0, np.int64)  # occupied voxels (sorted keys) and their point counts
        self._vc = np.zeros(0, np.int64)
        self._base: tuple | None = None  # (tree, xyz, normals, planarity) at the last rebuild
        self._recent: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # added since
        self._recent_n = 0
        self._recent_cat: tuple | None = None  # (tree, xyz, normals, planarity) of the recent points
        self._stale = True  # "rebuild": the map changed since its tree

    def _count(self, keys: np.ndarray, sign: int) -> None:
        """Add (``sign`` +1) or remove (-1) points of ``keys`` from the per-voxel counts."""
        if not len(keys):
            return
        uk, uc = np.unique(keys, return_counts=True)
        pos = np.searchsorted(self._vk, uk)
        posc = np.minimum(pos, max(len(self._vk) - 1, 0))
        found = (pos < len(self._vk)) & (self._vk[posc] == uk) if len(self._vk) else np.zeros(len(uk), bool)
        self._vc[pos[found]] += sign * uc[found]
        if sign > 0 and not found.all():
            vk = np.concatenate([self._vk, uk[~found]])
            vc = np.concatenate([self._vc, uc[~found]])
            o = np.argsort(vk)
            self._vk, self._vc = vk[o], vc[o]
        if sign < 0:
            live = self._vc > 0
            self._vk, self._vc = self._vk[live], self._vc[live]

    def __len__(self) -> int:
        return len(self.xyz)

    def add(self, T_world_scan: np.ndarray, xyz: np.ndarray, normals: np.ndarray | None = None,
            planarity: np.ndarray | None = None, describe=None) -> int:
        """Add a scan's points ``xyz [n, 3]`` (its own frame) at pose ``T_world_scan``; returns how many were kept.

        ``normals [n, 3]`` / ``planarity [n]`` (own frame), or ``describe(idx) -> (normals, planarity)`` of the
        kept points ``xyz[idx]`` only; neither: zero normals, planarity 1."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        n = len(xyz)
        sel = np.arange(n)
        if self.max_range_m > 0:
            sel = np.flatnonzero(np.einsum("ij,ij->i", xyz, xyz) <= self.max_range_m**2)
            xyz = xyz[sel]
        if not len(xyz):
            return 0
        T = np.asarray(T_world_scan, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        pw = xyz @ R.T + t
        keys = voxel_keys(pw, self.voxel_size_m)
        order = np.argsort(keys, kind="stable")  # within a voxel the scan's points stay in their order
        sk = keys[order]
        start = np.flatnonzero(np.r_[True, sk[1:] != sk[:-1]])
        rank = np.arange(len(sk)) - np.repeat(start, np.diff(np.r_[start, len(sk)]))
        pos = np.searchsorted(self._vk, sk)
        posc = np.minimum(pos, max(len(self._vk) - 1, 0))
        have = np.where((pos < len(self._vk)) & (self._vk[posc] == sk) if len(self._vk) else np.zeros(len(sk), bool),
                        self._vc[posc] if len(self._vc) else 0, 0)
        keep = np.empty(len(keys), bool)
        keep[order] = have + rank < self.max_points_per_voxel  # the map's points come first in a voxel
        kept = sel[keep]
        if not len(kept):
            return 0
        if normals is not None:
            nrm = np.asarray(normals, dtype=np.float64).reshape(n, 3)[kept]
            pl = np.ones(len(kept)) if planarity is None else np.asarray(planarity, dtype=np.float64).reshape(n)[kept]
        elif describe is not None:
            nrm, pl = describe(kept)
            nrm, pl = np.asarray(nrm, np.float64).reshape(-1, 3), np.asarray(pl, np.float64).reshape(-1)
        else:
            nrm, pl = np.zeros((len(kept), 3)), np.ones(len(kept))
        new = (pw[keep].astype(np.float32), (nrm @ R.T).astype(np.float32), pl.astype(np.float32))
        self._count(keys[keep], +1)
        self.xyz = np.concatenate([self.xyz, new[0]])
        self.normals = np.concatenate([self.normals, new[1]])
        self.planarity = np.concatenate([self.planarity, new[2]])
        self.keys = np.concatenate([self.keys, keys[keep]])
        self._recent.append(new)
        self._recent_n += len(kept)
        self._recent_cat = None
        self._stale = True
        return int(len(kept))

    def remove_far(self, origin: np.ndarray) -> int:
        """Drop every point farther than ``max_distance_m`` from ``origin [3]``; returns how many went."""
        d = self.xyz.astype(np.float64) - np.asarray(origin, dtype=np.float64)[None, :3]
        keep = np.einsum("ij,ij->i", d, d) <= self.max_distance_m**2
        gone = int(len(keep) - keep.sum())
        if gone:
            self._count(self.keys[~keep], -1)
            self.xyz, self.normals = self.xyz[keep], self.normals[keep]
            self.planarity, self.keys = self.planarity[keep], self.keys[keep]
            self._stale = True
        return gone

    # -- nearest neighbours (world frame) ---------------------------------------------------------
    def _rebuild(self) -> None:
        from scipy.spatial import cKDTree

        self._base = (cKDTree(self.xyz, balanced_tree=False), self.xyz, self.normals, self.planarity) if len(self) else None
        self._recent, self._recent_n, self._recent_cat = [], 0, None
        self._stale = False
        self.rebuilds += 1

    def prepare_search(self) -> None:
        """Bring the search structure up to date with the map (``nearest`` calls it too; call it to time it)."""
        if self.search == "rebuild":
            if self._stale or self._base is None:
                self._rebuild()
            return
        base_n = 0 if self._base is None else len(self._base[1])
        if self._base is None or self._recent_n > self.rebuild_fraction * base_n:
            self._rebuild()
        elif self._recent and self._recent_cat is None:
            from scipy.spatial import cKDTree

            xyz, nrm, pl = (np.concatenate(a) for a in zip(*self._recent, strict=True))
            self._recent = [(xyz, nrm, pl)]
            self._recent_cat = (cKDTree(xyz, balanced_tree=False), xyz, nrm, pl)

    def nearest(self, query: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The nearest map point of each ``query [n, 3]`` (world) within ``bound`` m: ``(dist [n] (inf: none),
        xyz [n, 3], normals [n, 3], planarity [n])``; rows without one hold the query itself, a zero normal
        and planarity 0."""
        self.prepare_search()
        q = np.asarray(query, dtype=np.float64).reshape(-1, 3)
        dist = np.full(len(q), np.inf)
        xyz, nrm, pl = q.astype(np.float32), np.zeros((len(q), 3), np.float32), np.zeros(len(q), np.float32)
        for part in (self._base, self._recent_cat):
            if part is None:
                continue
            tree, px, pn, pp = part
            d, i = tree.query(q, 1, distance_upper_bound=bound)
            better = d < dist
            if better.any():
                j = i[better]
                dist[better], xyz[better], nrm[better], pl[better] = d[better], px[j], pn[j], pp[j]
        return dist, xyz, nrm, pl

    def in_frame(self, T_world_frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The map's points and normals in the frame ``T_world_frame`` (float32 ``[M, 3]`` each)."""
        Ti = np.linalg.inv(np.asarray(T_world_frame, dtype=np.float64))
        R, t = Ti[:3, :3], Ti[:3, 3]
        return ((self.xyz @ R.T.astype(np.float32)) + t.astype(np.float32)).astype(np.float32), \
            (self.normals @ R.T.astype(np.float32)).astype(np.float32)

    def points_per_voxel(self) -> np.ndarray:
        """Points of every occupied voxel (for checks)."""
        return np.unique(self.keys, return_counts=True)[1] if len(self.keys) else np.zeros(0, np.int64)


def write_ply(path, xyz: np.ndarray) -> None:
    """A binary little-endian PLY of ``xyz [M, 3]`` (float32 vertices), written to a temporary name and renamed."""
    from pathlib import Path

    path = Path(path)
    xyz = np.ascontiguousarray(np.asarray(xyz, dtype="<f4").reshape(-1, 3))
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n").encode()
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(head)
        f.write(xyz.tobytes())
    tmp.replace(path)


# ---------------------------------------------------------------------------------------------
# scans for the map: the net's sample, the voxel cloud, normals on demand
# ---------------------------------------------------------------------------------------------
def prepare_scan(points: np.ndarray, params, seed: int) -> dict:
    """A scan for local-map odometry: ``preprocess_scan``'s sample (``xyz``, ``normals``, ``planarity``: the
    same points and values for the same parameters and seed) and its voxel cloud as ``dense_xyz`` (the
    same subset beyond ``dense_max_points``), but no normals of the cloud: ``describe(idx)`` computes
    them (and the planarity) for the points ``dense_xyz[idx]`` that the map keeps. ``params``: a
    ``PreprocessParams``."""
    from scipy.spatial import cKDTree

    from activelo_dist.data.preprocess import (
        crop_range,
        drop_ground,
        estimate_normals,
        sample_fixed,
        voxel_downsample,
    )

    pp = params
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise DataError(f"scan: expected an [M, >=3] point array, got shape {pts.shape}")
    xyz = pts[:, :3].astype(np.float64)
    xyz = crop_range(xyz[np.isfinite(xyz).all(axis=1)], pp.min_range_m, pp.max_range_m)
    if pp.remove_ground:
        xyz = drop_ground(xyz, pp.ground_height_m)
    if len(xyz) < 3:
        raise DataError(f"scan: {len(xyz)} points left after the range crop [{pp.min_range_m}, {pp.max_range_m}] m"
                        f"{' and ground removal' if pp.remove_ground else ''} (of {len(pts)}); need at least 3")
    cloud = voxel_downsample(xyz, pp.voxel_size_m)
    rng = np.random.default_rng(seed)
    sel = cloud[sample_fixed(len(cloud), int(pp.n_points), rng)]
    tree = cKDTree(cloud, balanced_tree=False)
    normals, planarity = estimate_normals(cloud, sel, pp.normal_radius_m, pp.normal_max_nn, return_planarity=True, tree=tree)
    cap = pp.dense_max_points if pp.dense_max_points > 0 else len(cloud)
    dense = cloud if len(cloud) <= cap else cloud[np.sort(rng.choice(len(cloud), int(cap), replace=False))]

    def describe(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, pl = estimate_normals(cloud, dense[idx], pp.normal_radius_m, pp.normal_max_nn, return_planarity=True, tree=tree)
        return n, pl

    return {"xyz": sel.astype(np.float32), "normals": normals.astype(np.float32), "planarity": planarity.astype(np.float32),
            "dense_xyz": dense.astype(np.float32), "describe": describe}


class MapScans:
    """``get(root, sequence_id, frame)``: ``prepare_scan`` of a KITTI-layout scan (as ``ScanCache.get``, no cache)."""

    def __init__(self, params, point_columns: int = 4):
        self.params = params
        self.point_columns = int(point_columns)

    def get(self, root, sequence_id: str, frame: int) -> dict:
        from pathlib import Path

        from activelo_dist.data.kitti import check_within_root, read_scan
        from activelo_dist.data.preprocess import frame_seed, scan_file

        src = scan_file(root, sequence_id, frame)
        if not src.is_file():
            raise DataError(f"{src}: scan file not found (sequence {sequence_id}, frame {frame})")
        check_within_root(src, Path(root))
        pts = read_scan(src, self.point_columns)
        try:
            return prepare_scan(pts, self.params, frame_seed(self.params.seed, sequence_id, frame))
        except DataError as exc:
            raise DataError(f"{src} (sequence {sequence_id}, frame {frame}): {exc}") from None
