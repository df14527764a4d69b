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
points in that voxel is below the cap.
"""

from __future__ import annotations

import numpy as np

from activelo_dist.errors import ConfigError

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
                 max_range_m: float = 0.0):
        if voxel_size_m <= 0 or max_points_per_voxel < 1 or max_distance_m <= 0 or max_range_m < 0:
            raise ConfigError(f"local map: voxel_size_m ({voxel_size_m}) and max_distance_m ({max_distance_m}) must be "
                              f"> 0, max_points_per_voxel ({max_points_per_voxel}) >= 1, max_range_m ({max_range_m}) >= 0")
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
            planarity: np.ndarray | None = None) -> int:
        """Add a scan's points ``xyz [n, 3]`` (its own frame) at pose ``T_world_scan``; returns how many were kept."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        n = len(xyz)
        nrm = np.zeros((n, 3)) if normals is None else np.asarray(normals, dtype=np.float64).reshape(n, 3)
        pl = np.ones(n) if planarity is None else np.asarray(planarity, dtype=np.float64).reshape(n)
        if self.max_range_m > 0:
            near = np.einsum("ij,ij->i", xyz, xyz) <= self.max_range_m**2
            xyz, nrm, pl = xyz[near], nrm[near], pl[near]
        if not len(xyz):
            return 0
        T = np.asarray(T_world_scan, dtype=np.float64)
        R, t = T[:3, :3], T[:3, 3]
        pw = xyz @ R.T + t
        nw = nrm @ R.T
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
        self._count(keys[keep], +1)
        self.xyz = np.concatenate([self.xyz, pw[keep].astype(np.float32)])
        self.normals = np.concatenate([self.normals, nw[keep].astype(np.float32)])
        self.planarity = np.concatenate([self.planarity, pl[keep].astype(np.float32)])
        self.keys = np.concatenate([self.keys, keys[keep]])
        return int(keep.sum())

    def remove_far(self, origin: np.ndarray) -> int:
        """Drop every point farther than ``max_distance_m`` from ``origin [3]``; returns how many went."""
        d = self.xyz.astype(np.float64) - np.asarray(origin, dtype=np.float64)[None, :3]
        keep = np.einsum("ij,ij->i", d, d) <= self.max_distance_m**2
        gone = int(len(keep) - keep.sum())
        if gone:
            self._count(self.keys[~keep], -1)
            self.xyz, self.normals = self.xyz[keep], self.normals[keep]
            self.planarity, self.keys = self.planarity[keep], self.keys[keep]
        return gone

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
