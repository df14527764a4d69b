"""Point-cloud preprocessing of one LiDAR scan, and the on-disk cache of its result.

Per scan, in order (each a function below):

1. ``crop_range``      keep points with ``min_range_m <= |p| <= max_range_m``
2. ``drop_ground``     optionally drop points below ``ground_height_m`` (z, sensor frame)
3. ``voxel_downsample`` open3d voxel grid (one averaged point per ``voxel_size_m`` cell)
4. ``sample_fixed``    exactly ``n_points`` points, drawn without replacement in a random order from a
                       generator seeded by ``(seed, sequence, frame)`` (padded by repetition when the
                       scan has fewer). The random order matters: the net's pyramid takes even strides
                       of it, which are then random subsets at no cost.
5. ``estimate_normals`` PCA normals of the sampled points from their neighbourhood in the whole voxel
                       cloud (hybrid kNN/radius search as open3d's), oriented towards the sensor (origin)
6. dense target        (``dense_max_points > 0``) the whole voxel cloud (at most ``dense_max_points``,
                       a seeded random subset beyond) with normals at every point: the net matches
                       its source sample against this cloud at the finest level and in the loss, so
                       that two independent samples never have to meet (docs/model.md)

``preprocess_scan`` returns ``{"xyz": [N, 3] float32, "normals": [N, 3] float32, "planarity": [N]}`` plus
``"dense_xyz", "dense_normals" [M, 3], "dense_planarity" [M]`` (float32) when the dense target is on.
Planarity (``estimate_normals``) tells a real surface from a single ring or an isolated echo. ``ScanCache`` stores it
under ``<cache_root>/<params hash>/<root tag>/<sequence_id>/<frame:06d>.scan`` (``.src.scan``: a scan
used only as a source, without the dense target), a small raw format (``write_scan_arrays``: a JSON
header, then the arrays' bytes; ~10x faster to read than an ``.npz``), written atomically; the scan
file's size and mtime are kept and checked, so a rewritten scan is recomputed.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from activelo_dist.config import PreprocessParams
from activelo_dist.data.kitti import check_sequence_id, check_within_root, read_scan
from activelo_dist.data.outputs import temp_path
from activelo_dist.errors import DataError, StorageError

if TYPE_CHECKING:  # annotation only: this layer takes plain parameters, the config stays in the caller
    from activelo_dist.config import PreprocessingConfig

logger = logging.getLogger(__name__)

# Bump when the algorithm changes in a way the parameters do not capture (invalidates caches).
# 4: closed-form 3x3 eigen-decomposition, pair search for the whole cloud; 5: the sample's normals
# always from per-point queries (a source-only entry and a full one then hold the same sample)
PREPROCESS_VERSION = 5


def params_key(params: PreprocessParams) -> str:
    """Stable short hash of the parameters (and the algorithm version): the cache folder's name."""
    blob = json.dumps({"v": PREPROCESS_VERSION, **params.model_dump()}, sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


def preprocess_params(pre_cfg: PreprocessingConfig) -> PreprocessParams:
    """Factory: the scan's settings (``PreprocessParams``) of the ``preprocessing`` config section."""
    return PreprocessParams.of(pre_cfg)


def frame_seed(seed: int, sequence_id: str, frame: int) -> int:
    """Deterministic per-scan seed (independent of Python's hash randomisation)."""
    h = hashlib.sha1(f"{int(seed)}/{sequence_id}/{int(frame)}".encode()).digest()
    return int.from_bytes(h[:8], "little")


# ---------------------------------------------------------------------------------------------
# steps
# ---------------------------------------------------------------------------------------------
def crop_range(xyz: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    r = np.linalg.norm(xyz, axis=1)
    return xyz[(r >= min_range_m) & (r <= max_range_m)]


def drop_ground(xyz: np.ndarray, ground_height_m: float) -> np.ndarray:
    return xyz[xyz[:, 2] > ground_height_m]


def voxel_downsample(xyz: np.ndarray, voxel_size_m: float) -> np.ndarray:
    """open3d voxel grid: the mean of the points in each ``voxel_size_m`` cell. ``[M, 3] -> [M', 3]``."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
    return np.asarray(pcd.voxel_down_sample(voxel_size_m).points)


def _neighbourhood_covariance(cloud: np.ndarray, query: np.ndarray, idx: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[n, 6]`` covariance (xx, xy, xz, yy, yz, zz) of each query's valid neighbours ``cloud[idx[i, valid[i]]]``.

    Accumulated over the valid (query, neighbour) pairs only (``bincount``), not over the padded
    ``[n, k, 3]`` block: a 1 m radius on a 0.3 m voxel cloud keeps ~9 of the 30 requested
    neighbours, so this does a third of the work of the dense form and none of its temporaries.
    Offsets are taken from the query point (its neighbourhood is local: no cancellation).
    """
    n = len(query)
    rows, cols = np.nonzero(valid)
    d = cloud[idx[rows, cols]] - query[rows]  # [P, 3]
    cnt = np.maximum(np.bincount(rows, minlength=n), 1).astype(np.float64)
    mean = [np.bincount(rows, d[:, a], n) / cnt for a in range(3)]
    return np.stack([np.bincount(rows, d[:, a] * d[:, b], n) / cnt - mean[a] * mean[b] for a, b in _UPPER], 1)


_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the six entries of a symmetric 3x3, row-major


def _cloud_covariance(cloud: np.ndarray, tree, radius_m: float, max_nn: int) -> tuple[np.ndarray, np.ndarray]:
    """``([M, 6] covariance, [M] neighbour count)`` of every point's ``max_nn`` nearest cloud points
    within ``radius_m`` (itself included), the same neighbourhoods as a ``query(k, radius)`` per point.

    The whole cloud's normals (the dense target's) at a third of the cost of that query: every pair
    within the radius comes from one ``query_pairs`` (each pair found once, added to both ends), and
    only the points with more than ``max_nn`` such neighbours (dense ground) are queried for their
    ``max_nn`` nearest.
    """
    M = len(cloud)
    k = min(int(max_nn), M)
    pr = tree.query_pairs(radius_m, output_type="ndarray")
    i, j = pr[:, 0], pr[:, 1]
    d = cloud[j] - cloud[i]  # offset of j from i; i's from j is -d, with the same products
    count = 1 + np.bincount(i, minlength=M) + np.bincount(j, minlength=M)  # itself at offset 0
    cnt = count.astype(np.float64)
    mean = [(np.bincount(i, d[:, a], M) - np.bincount(j, d[:, a], M)) / cnt for a in range(3)]
    cov = np.stack([(np.bincount(i, d[:, a] * d[:, b], M) + np.bincount(j, d[:, a] * d[:, b], M)) / cnt - mean[a] * mean[b]
                    for a, b in _UPPER], 1)
    over = np.flatnonzero(count > k)
    if len(over):  # more than max_nn within the radius: the max_nn nearest only, as open3d's hybrid search
        dist, idx = tree.query(cloud[over], k, distance_upper_bound=radius_m)
        cov[over] = _neighbourhood_covariance(cloud, cloud[over], idx.reshape(len(over), k),
                                              np.isfinite(dist).reshape(len(over), k))
        count[over] = k
    return cov, count


def eig_sym3(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigen-decomposition of many symmetric 3x3 matrices in closed form, vectorised.

    ``cov [n, 6]`` (xx, xy, xz, yy, yz, zz) -> ``(eigenvalues [n, 3] ascending, unit eigenvector of the
    smallest [n, 3])``. The eigenvalues by the trigonometric formula of the characteristic cubic
    (each matrix scaled by its largest entry first); the eigenvector as the longest cross product
    of two rows of ``A - λ1 I`` (orthogonal to both, so to the other eigenvectors). ~5x faster
    than ``numpy.linalg.eigh`` on a batch of 3x3s; the same normal (|cos| > 1 - 1e-9) wherever
    λ1 < λ2. Where λ1 = λ2 (the neighbours lie on a line) the normal is any direction orthogonal
    to the line, as with ``eigh`` (and planarity is 0 there); with no spread at all, any direction.
    """
    s = np.abs(cov).max(1)
    s = np.where(s > 0, s, 1.0)
    a00, a01, a02, a11, a12, a22 = (cov[:, c] / s for c in range(6))
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0)
    det = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
    phi = np.arccos(np.clip(det / (2.0 * np.where(p > 0, p, 1.0) ** 3), -1.0, 1.0)) / 3.0
    l3 = q + 2.0 * p * np.cos(phi)
    l1 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    l2 = 3.0 * q - l1 - l3
    m00, m11, m22 = a00 - l1, a11 - l1, a22 - l1  # rows (m00, a01, a02), (a01, m11, a12), (a02, a12, m22)
    cands = (
        np.stack([a01 * a12 - a02 * m11, a02 * a01 - m00 * a12, m00 * m11 - a01 * a01], 1),
        np.stack([a01 * m22 - a02 * a12, a02 * a02 - m00 * m22, m00 * a12 - a01 * a02], 1),
        np.stack([m11 * m22 - a12 * a12, a12 * a02 - a01 * m22, a01 * a12 - m11 * a02], 1),
    )
    v, nv = cands[0], (cands[0] * cands[0]).sum(1)
    for c in cands[1:]:
        nc = (c * c).sum(1)
        longer = nc > nv
        v, nv = np.where(longer[:, None], c, v), np.where(longer, nc, nv)
    nv = np.sqrt(nv)
    r2 = np.stack([m00 * m00 + a01 * a01 + a02 * a02, a01 * a01 + m11 * m11 + a12 * a12,
                   a02 * a02 + a12 * a12 + m22 * m22], 1)  # squared row lengths [n, 3]
    flat = nv <= 1e-9 * r2.max(1)  # the rows are parallel (an exact line) or zero (no spread at all)
    if flat.any():  # then any direction orthogonal to the line (to the longest row) is an eigenvector
        f = np.flatnonzero(flat)
        rows = np.stack([np.stack([m00[f], a01[f], a02[f]], 1), np.stack([a01[f], m11[f], a12[f]], 1),
                         np.stack([a02[f], a12[f], m22[f]], 1)], 1)  # [f, 3, 3], only where needed
        r = rows[np.arange(len(f)), r2[f].argmax(1)]  # [f, 3]
        e = np.eye(3)[np.abs(r).argmin(1)]  # the axis least along r
        o = np.cross(r, e)
        on = np.linalg.norm(o, axis=1)
        v[flat] = np.where((on > 0)[:, None], o / np.where(on > 0, on, 1.0)[:, None], np.array([0.0, 0.0, 1.0]))
        nv[flat] = 1.0
    return np.stack([l1, l2, l3], 1) * s[:, None], v / nv[:, None]


def estimate_normals(cloud: np.ndarray, query: np.ndarray, radius_m: float, max_nn: int,
                     return_planarity: bool = False, tree=None) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """PCA normals at ``query [n, 3]`` from the neighbourhood in ``cloud [M, 3]`` (the ``max_nn``
    nearest points within ``radius_m``, as open3d's ``KDTreeSearchParamHybrid``), oriented towards
    the sensor at the origin. ``-> [n, 3]``.

    Only the sampled points need normals, so this runs on ``n_points`` queries instead of the whole
    voxel cloud (~10x faster than open3d's all-points estimate on a KITTI scan, same normals); when
    ``query`` is ``cloud`` itself (the dense target) every neighbourhood comes from one pair search
    (``_cloud_covariance``).

    ``return_planarity``: also ``(λ2 − λ1) / λ3 [n]`` of the neighbourhood covariance (eigenvalues
    λ1 <= λ2 <= λ3): ~1 on a plane, ~0 on a line (a single scan ring, where the normal is not
    defined) and in a blob, 0 where fewer than 3 neighbours exist (an isolated echo, e.g. a flake).
    ``tree``: a ``cKDTree`` of ``cloud`` already built (built here otherwise).
    """
    from scipy.spatial import cKDTree

    k = min(int(max_nn), len(cloud))
    tree = cKDTree(cloud, balanced_tree=False) if tree is None else tree
    if query is cloud:
        cov, count = _cloud_covariance(cloud, tree, radius_m, k)
    else:
        dist, idx = tree.query(query, k, distance_upper_bound=radius_m)
        valid = np.isfinite(dist).reshape(len(query), k)  # missing neighbours come back as inf / index len(cloud)
        cov = _neighbourhood_covariance(cloud, query, idx.reshape(len(query), k), valid)
        count = valid.sum(1)
    evals, n = eig_sym3(cov)  # n: eigenvector of the smallest eigenvalue
    n = np.where(((n * query).sum(1) > 0)[:, None], -n, n)  # towards the origin: n . (0 - p) > 0
    # Fewer than 3 neighbours: no plane; use the viewing direction instead.
    bad = count < 3
    if bad.any():
        v = -query[bad]
        n[bad] = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    if not return_planarity:
        return n
    ev = np.maximum(evals, 0.0)
    planarity = np.where(bad, 0.0, (ev[:, 1] - ev[:, 0]) / np.maximum(ev[:, 2], 1e-12))
    return n, np.clip(planarity, 0.0, 1.0)


def sample_fixed(n_available: int, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of exactly ``n_points`` points in random order; repeats only when too few exist."""
    if n_available >= n_points:
        return rng.choice(n_available, n_points, replace=False)
    idx = np.concatenate([np.arange(n_available), rng.choice(n_available, n_points - n_available, replace=True)])
    return rng.permutation(idx)


def preprocess_scan(
    points: np.ndarray,
    min_range_m: float = 1.0,
    max_range_m: float = 60.0,
    remove_ground: bool = False,
    ground_height_m: float = -1.5,
    voxel_size_m: float = 0.3,
    normal_radius_m: float = 1.0,
    normal_max_nn: int = 30,
    n_points: int = 512,
    seed: int = 0,
    dense_max_points: int = 0,
) -> dict:
    """One scan ``[M, >=3]`` -> ``{"xyz": [n_points, 3] float32, "normals": [n_points, 3] float32}``
    (+ ``dense_xyz``/``dense_normals [M', 3]`` with ``dense_max_points > 0``)."""
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise DataError(f"scan: expected an [M, >=3] point array, got shape {pts.shape}")
    xyz = pts[:, :3].astype(np.float64)
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    xyz = crop_range(xyz, min_range_m, max_range_m)
    if remove_ground:
        xyz = drop_ground(xyz, ground_height_m)
    if len(xyz) < 3:
        raise DataError(
            f"scan: {len(xyz)} points left after the range crop [{min_range_m}, {max_range_m}] m"
            f"{' and ground removal' if remove_ground else ''} (of {len(pts)}); need at least 3"
        )
    cloud = voxel_downsample(xyz, voxel_size_m)  # [M, 3]
    rng = np.random.default_rng(seed)
    pick = sample_fixed(len(cloud), int(n_points), rng)
    sel = cloud[pick]
    # The sample's normals always from per-point queries, whether or not a dense target follows:
    # a source-only scan (``dense_max_points=0``) then holds exactly the sample of a full one.
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud, balanced_tree=False)  # sliding midpoint: ~10 % faster to build and search
    normals, planarity = estimate_normals(cloud, sel, normal_radius_m, normal_max_nn, return_planarity=True, tree=tree)
    out = {"xyz": sel.astype(np.float32), "normals": normals.astype(np.float32), "planarity": planarity.astype(np.float32)}
    if dense_max_points > 0:
        whole = len(cloud) <= dense_max_points  # the dense target is the whole cloud
        dense = cloud if whole else cloud[np.sort(rng.choice(len(cloud), int(dense_max_points), replace=False))]
        dn, dp = estimate_normals(cloud, dense, normal_radius_m, normal_max_nn, return_planarity=True, tree=tree)
        out["dense_xyz"] = dense.astype(np.float32)
        out["dense_normals"] = dn.astype(np.float32)
        out["dense_planarity"] = dp.astype(np.float32)
    return out


# ---------------------------------------------------------------------------------------------
# cache
# ---------------------------------------------------------------------------------------------
def scan_file(root: str | Path, sequence_id: str, frame: int) -> Path:
    return Path(root) / "sequences" / str(sequence_id) / "velodyne" / f"{int(frame):06d}.bin"


@functools.lru_cache(maxsize=256)  # a resolve() per scan costs more than reading the scan's cache entry
def _root_tag(root: str | Path) -> str:
    return hashlib.sha1(str(Path(root).expanduser().resolve()).encode()).hexdigest()[:8]


class ScanCache:
    """Preprocessed scans on disk, keyed by (parameters, dataset root, sequence, frame).

    ``cache_root=None`` computes every time and stores nothing (``preprocessing.cache: false``).
    Safe for many processes at once: files are written to a unique temporary name and renamed.
    """

    def __init__(self, cache_root: str | Path | None, params: PreprocessParams, point_columns: int = 4):
        # the scan's settings only (a whole preprocessing section, ``cache`` included, is cut down to them)
        self.params = params = params if type(params) is PreprocessParams else PreprocessParams.of(params)
        self.point_columns = int(point_columns)
        self.dir = None if cache_root is None else Path(cache_root) / params_key(params)
        if self.dir is not None:
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
                meta = self.dir / "params.json"
                if not meta.exists():
                    _atomic_write_bytes(meta, json.dumps(params.model_dump(), indent=1).encode())
            except OSError as exc:
                raise StorageError(f"{self.dir}: cannot create the preprocessing cache ({exc})") from None

    def __repr__(self) -> str:
        return f"ScanCache({str(self.dir)!r}, key={params_key(self.params)})"

    def __reduce__(self):  # picklable into Ray tasks/actors
        return (_rebuild_cache, (None if self.dir is None else str(self.dir.parent), self.params.model_dump(), self.point_columns))

    def path(self, root: str | Path, sequence_id: str, frame: int, dense: bool = True) -> Path | None:
        """Where the scan's entry lies: ``<frame>.scan`` (full), ``<frame>.src.scan`` (``dense=False``: the
        sample only, for a scan used only as a source; ``dense_max_points > 0`` only)."""
        if self.dir is None:
            return None
        # a checked id: "../x" would put cache files outside the cache folder
        folder = self.dir / _root_tag(root) / check_sequence_id(sequence_id, str(root))
        return folder / (f"{int(frame):06d}.scan" if dense or not self._has_dense else f"{int(frame):06d}.src.scan")

    @property
    def _has_dense(self) -> bool:
        return self.params.dense_max_points > 0

    def compute(self, root: str | Path, sequence_id: str, frame: int, dense: bool = True) -> dict:
        """The preprocessed scan, computed (no cache). ``dense=False``: without the dense target, at
        a fraction of the cost; its sample (xyz, normals, planarity) is exactly that of the full one."""
        src = scan_file(root, sequence_id, frame)
        check_within_root(src, Path(root))
        pts = read_scan(src, self.point_columns)
        kw = {**self.params.model_dump(), "seed": frame_seed(self.params.seed, sequence_id, frame)}
        if not dense:
            kw["dense_max_points"] = 0
        try:
            return preprocess_scan(pts, **kw)
        except DataError as exc:
            raise DataError(f"{src} (sequence {sequence_id}, frame {frame}): {exc}") from None

    def _load(self, path: Path | None, stamp: np.ndarray) -> dict | None:
        if path is None or not path.exists():
            return None
        try:
            z = read_scan_arrays(path)
            if np.array_equal(z["stamp"], stamp) and z["xyz"].shape == (self.params.n_points, 3):
                return {k: v for k, v in z.items() if k != "stamp"}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            logger.warning("%s: unreadable cache entry, recomputing (%s)", path, exc)
        return None

    def get(self, root: str | Path, sequence_id: str, frame: int, dense: bool = True) -> dict:
        """The preprocessed scan; computed and stored on a miss (or when the scan file changed).

        ``dense=False`` (a scan used only as a source, e.g. by AIS scoring): the sample only is
        needed, so a full entry serves if there is one, else a sample-only entry is computed and
        stored beside where the full one would be (its dense arrays are then absent).
        """
        src = scan_file(root, sequence_id, frame)
        try:
            st = src.stat()
        except FileNotFoundError:
            raise DataError(f"{src}: scan file not found (sequence {sequence_id}, frame {frame})") from None
        stamp = np.array([st.st_size, st.st_mtime_ns], dtype=np.int64)
        full = self.path(root, sequence_id, frame)
        hit = self._load(full, stamp)
        light = not dense and self._has_dense
        if hit is None and light:
            hit = self._load(self.path(root, sequence_id, frame, dense=False), stamp)
        if hit is not None:
            return {k: v for k, v in hit.items() if not k.startswith("dense_")} if light else hit
        out = self.compute(root, sequence_id, frame, dense=not light)
        path = self.path(root, sequence_id, frame, dense=not light)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            _atomic_write_scan(path, {**out, "stamp": stamp})
        return out

    def has(self, root: str | Path, sequence_id: str, frame: int) -> bool:
        """A full entry exists (what training needs; a sample-only one does not count)."""
        path = self.path(root, sequence_id, frame)
        return path is not None and path.exists()


def _rebuild_cache(cache_root, params: dict, point_columns: int) -> ScanCache:
    return ScanCache(cache_root, PreprocessParams.from_dict(params), point_columns)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = temp_path(path)
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _atomic_write_scan(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = temp_path(path)
    try:
        write_scan_arrays(tmp, arrays)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise StorageError(f"{path}: cannot write the preprocessed scan ({exc})") from None


# The cache entry format: MAGIC, the header's length (uint32 LE), a JSON header [[name, dtype,
# shape], ...], then each array's bytes (C order) in the header's order. Plain numeric dtypes only.
_MAGIC = b"ALOSCAN1"
_DTYPES = frozenset(np.dtype(t).str for t in ("<f4", "<f8", "<i4", "<i8", "<i2", "|u1", "|b1"))


def write_scan_arrays(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Write named numeric arrays to ``path`` (the cache entry format)."""
    items = [(k, np.ascontiguousarray(v)) for k, v in arrays.items()]
    for k, v in items:
        if v.dtype.str not in _DTYPES:
            raise ValueError(f"{k}: dtype {v.dtype} is not stored in a scan cache entry")
    header = json.dumps([[k, v.dtype.str, list(v.shape)] for k, v in items]).encode()
    with open(path, "wb") as f:
        f.write(_MAGIC + len(header).to_bytes(4, "little") + header)
        for _, v in items:
            f.write(v.tobytes())


def read_scan_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """Read a file of ``write_scan_arrays`` (writable arrays). ``ValueError`` for anything else
    (another format, a truncated file, a header that does not match the size)."""
    with open(path, "rb") as f:
        buf = bytearray(os.fstat(f.fileno()).st_size)
        n = f.readinto(buf)
    if n != len(buf) or buf[:8] != _MAGIC or len(buf) < 12:
        raise ValueError("not a preprocessed-scan file")
    h = int.from_bytes(buf[8:12], "little")
    header = json.loads(bytes(buf[12:12 + h]))
    off, out = 12 + h, {}
    for name, dt, shape in header:
        if dt not in _DTYPES:
            raise ValueError(f"{name}: unexpected dtype {dt}")
        dtype = np.dtype(dt)
        count = int(np.prod(shape, dtype=np.int64))
        if off + count * dtype.itemsize > len(buf):
            raise ValueError(f"{name}: truncated")
        out[str(name)] = np.frombuffer(buf, dtype, count, off).reshape(shape)
        off += count * dtype.itemsize
    if off != len(buf):
        raise ValueError("trailing bytes")
    return out
