"""Odometry against a local map: the net (or plain point-to-plane ICP) registers each scan to a
voxel map of the past registered scans (``data.local_map.VoxelMap``), as KISS-ICP does.

Per scan ``j`` (after the first, which founds the map and the world frame):

1. **Prediction**: constant velocity, ``T_init = T_{j-2, j-1}`` (the last estimated motion).
2. **Target**: the map. The net's pyramid levels match the scan's sample against the previous
   scan's sample (``coarse="scan"``, as frame to frame; the previous scan's pyramid is kept from
   its own turn), only for the second scan, which has no motion to predict from (``"first"``,
   default), or never (``"none"``); its dense refinement then matches the sample
   against the map: nearest map points (``VoxelMap.nearest``, world frame) moved into the previous
   scan's frame, the learned ``DenseWeight`` times their planarity times the gate (times a
   Geman-McClure kernel with ``robust_kernel`` > 0). ``method="icp"`` skips the net: the project's
   point-to-plane solver (``model.solver``) iterates hard nearest neighbours in the map with the
   target's planarity and the gate as the only weights (no learned weight), from the same prediction.
3. **Adaptive gate** (KISS-ICP's ``AdaptiveThreshold``): the deviation of each estimate from its
   prediction, ``e = |t| + 2 r_max sin(theta / 2)`` (``r_max`` the preprocessing range), is kept
   when the motion exceeds ``min_motion_m``; ``sigma = sqrt(mean e^2)`` (``initial_threshold_m``
   before any sample) and the dense correspondence gate is ``3 sigma`` clipped to
   ``[gate_min_m, gate_max_m]`` (``gate_max_m`` 0: the checkpoint's ``dense_max_corr_m``, the gate
   the net was trained with).
4. **Map update**: the scan's dense cloud is added at its estimated pose, with normals and planarity
   from preprocessing (``normals="all"``) or computed for the kept points only (``"kept"``,
   ``data.local_map.prepare_scan``); points farther than ``max_distance_m`` from it are dropped.

``T_world_lidar`` of every scan is returned; ``timings`` holds the seconds spent in each part.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from activelo_dist.config import LocalMapConfig
from activelo_dist.core.se3 import rotation_angle, se3_inverse
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.data.local_map import MapScans, VoxelMap
from activelo_dist.data.preprocess import PreprocessParams, ScanCache
from activelo_dist.errors import ConfigError, DataError
from activelo_dist.model.net import OdometryNet, _small, level_sizes, scan_graphs, stride_index_np
from activelo_dist.model.solver import point_to_plane_step, rotate, solve_point_to_plane, transform

INFERENCE_MODES = ("frame_to_frame", "local_map")
MAP_METHODS = ("net", "icp")


# The settings are the ``model.local_map`` config section (``config.LocalMapConfig``); the ICP
# baseline's stopping rule is fixed: at most this many iterations, or an update below both tolerances.
ICP_ITERATIONS = 50
ICP_TOL_M = 1e-4
ICP_TOL_RAD = 1e-5
# the first version's choices (docs/model.md: the speed table's "before" column)
FIRST_VERSION = {"search": "rebuild", "normals": "all", "coarse": "scan", "robust_kernel": 0.0, "dense_iterations": 0}


def source_params(meta: dict, params: LocalMapConfig, base: dict | None = None) -> PreprocessParams:
    """The checkpoint's preprocessing with ``source_points`` source points (when set) and a dense target."""
    pre = dict(meta.get("preprocess") or base or {})
    if params.source_points > 0:
        pre["n_points"] = int(params.source_points)
    pp = PreprocessParams.from_dict(pre)
    if pp.dense_max_points <= 0:
        raise ConfigError("local_map inference needs a dense target (preprocessing.dense_max_points > 0): the map is "
                          "built from each scan's dense cloud")
    return pp


def scan_source(pp: PreprocessParams, params: LocalMapConfig, cache_root=None, point_columns: int = 4):
    """Where the scans come from: ``MapScans`` (no normals of the cloud beyond what the map keeps) or, with
    ``normals="all"``, the preprocessing cache (every cloud point's normals, as training has them)."""
    if params.normals == "kept":
        return MapScans(pp, point_columns)
    return ScanCache(cache_root, pp, point_columns)


class AdaptiveThreshold:
    """KISS-ICP's adaptive correspondence threshold from the deviation of estimates from predictions."""

    def __init__(self, initial_threshold_m: float, min_motion_m: float, max_range_m: float):
        self.initial = float(initial_threshold_m)
        self.min_motion = float(min_motion_m)
        self.max_range = float(max_range_m)
        self.sse = 0.0
        self.n = 0

    def update(self, deviation: np.ndarray) -> None:
        theta = float(rotation_angle(deviation[:3, :3]))
        err = float(np.linalg.norm(deviation[:3, 3])) + 2.0 * self.max_range * np.sin(theta / 2.0)
        if err > self.min_motion:
            self.sse += err * err
            self.n += 1

    @property
    def sigma(self) -> float:
        return self.initial if self.n < 1 else float(np.sqrt(self.sse / self.n))


@dataclass
class LocalMapOdometry:
    """Feed prepared scans (``ScanCache`` or ``MapScans`` dicts with a dense cloud) in order; ``register``
    returns each pose."""

    model: OdometryNet | None
    params: LocalMapConfig
    max_range_m: float = 60.0  # of the preprocessing: scales the rotation part of the model error
    method: str = "net"
    timings: dict = field(default_factory=dict)
    clock: Callable[[], float] = time.perf_counter  # of ``timings`` (``time.process_time``: CPU seconds)

    def __post_init__(self):
        if self.method not in MAP_METHODS:
            raise ConfigError(f"local map: method must be one of {MAP_METHODS}, got {self.method!r}")
        if self.method == "net" and self.model is None:
            raise ConfigError("local map: method 'net' needs a model")
        p = self.params
        self.map = VoxelMap(p.voxel_size_m, p.max_points_per_voxel, p.max_distance_m, p.max_range_m, p.search,
                            p.rebuild_fraction)
        self.threshold = AdaptiveThreshold(p.initial_threshold_m, p.min_motion_m, self.max_range_m)
        trained_gate = self.model.params.dense_max_corr_m if self.model is not None else 1.0
        self.gate_max = p.gate_max_m if p.gate_max_m > 0 else trained_gate
        self.poses: list[np.ndarray] = []
        self.prev: dict | None = None
        self.prev_enc: tuple | None = None  # the previous scan's pyramid (points, normals, features)
        self.T_last = np.eye(4)
        self.gates: list[float] = []
        for k in ("map", "register", "update"):
            self.timings.setdefault(k, 0.0)

    def gate(self) -> float:
        return float(np.clip(3.0 * self.threshold.sigma, min(self.params.gate_min_m, self.gate_max), self.gate_max))

    def register(self, scan: dict) -> np.ndarray:
        """The pose ``T_world_lidar [4, 4]`` of the next scan (``xyz``/``normals``/``planarity`` sample and ``dense_*``)."""
        if "dense_xyz" not in scan:
            raise DataError("local map: a scan without its dense cloud (preprocessing.dense_max_points is 0)")
        if self.prev is None:
            T = np.eye(4)
            if self.method == "net":
                self.prev_enc = self._encode(scan)
        else:
            t0 = self.clock()
            T_world_prev = self.poses[-1]
            self.map.prepare_search()
            t1 = self.clock()
            gate = self.gate()
            self.gates.append(gate)
            T_rel = self._net(scan, T_world_prev, gate) if self.method == "net" else self._icp(scan, T_world_prev, gate)
            t2 = self.clock()
            if not np.all(np.isfinite(T_rel)):
                raise DataError(f"local map: scan {len(self.poses)}: registration returned a non-finite transform")
            self.threshold.update(se3_inverse(self.T_last) @ T_rel)
            self.T_last = T_rel
            T = T_world_prev @ T_rel
            self.timings["map"] += t1 - t0
            self.timings["register"] += t2 - t1
        t3 = self.clock()
        self.map.add(T, scan["dense_xyz"], scan.get("dense_normals"), scan.get("dense_planarity"), scan.get("describe"))
        self.map.remove_far(T[:3, 3])
        self.timings["update"] += self.clock() - t3
        self.poses.append(T)
        self.prev = scan
        return T.copy()

    @torch.no_grad()
    def _encode(self, scan: dict) -> tuple:
        """The scan's pyramid: points, normals and features per level (the net's encoder on one cloud: the
        same values as inside a batch, so a scan's features serve again as the next scan's target)."""
        assert self.model is not None
        p = self.model.params
        xyz = np.asarray(scan["xyz"], np.float32)
        N = len(xyz)
        idx = [stride_index_np(N, n) for n in level_sizes(N, p.levels, p.level_ratio, p.min_level_points)]
        x = torch.from_numpy(xyz)[None]
        nr = torch.from_numpy(np.asarray(scan["normals"], np.float32))[None]
        ps, ns = [x[:, i] for i in idx], [nr[:, i] for i in idx]
        fs = self.model.encoder(ps, ns, scan_graphs(xyz, p))
        return ps, ns, fs, idx[-1]

    def _map_matches(self, ps_w: torch.Tensor, T_world_prev: np.ndarray, bound: float):
        """Nearest map points of the warped source ``ps_w [1, n, 3]`` (previous scan's frame), in that frame:
        ``(dist [1, n], q [1, n, 3], n_q [1, n, 3], planarity [1, n])`` (float32)."""
        R, t = T_world_prev[:3, :3], T_world_prev[:3, 3]
        pw = ps_w[0].double().numpy() @ R.T + t
        dist, q, nq, pl = self.map.nearest(pw, bound)
        q = (q.astype(np.float64) - t) @ R
        nq = nq.astype(np.float64) @ R
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))[None]  # noqa: E731
        return f(dist), f(q), f(nq), f(pl)

    @torch.no_grad()
    def _net(self, scan: dict, T_world_prev: np.ndarray, gate: float) -> np.ndarray:
        """The net's pose of the scan in the previous scan's frame: its pyramid levels (``coarse="scan"``:
        the sample against the previous sample, as ``OdometryNet.forward``), then the dense refinement
        with hard nearest neighbours in the map, the learned ``DenseWeight`` times the map point's
        planarity times the gate (times the robust kernel, when on), stopping at the net's tolerance."""
        assert self.model is not None and self.prev_enc is not None
        net, p, lp = self.model, self.model.params, self.params
        ps, ns, fs, i_fine = enc = self._encode(scan)
        T = torch.from_numpy(self.T_last.copy())[None]
        if lp.coarse == "scan" or (lp.coarse == "first" and len(self.poses) == 1):
            pt, nt, ft, _ = self.prev_enc
            for step, lv in enumerate(net.step_levels):
                ps_w, ns_w = transform(T, ps[lv]), rotate(T, ns[lv])
                q_hat, n_hat, w = net.corr[step](ps_w, ns_w, fs[lv], pt[lv], nt[lv], ft[lv], p.corr_knn)
                T = solve_point_to_plane(ps_w, q_hat, n_hat, w, p.damping, p.solver_iterations) @ T
        self.prev_enc = enc
        Kt = p.dense_iterations if net.dense is not None else 0
        K = lp.dense_iterations if lp.dense_iterations > 0 else Kt
        if net.dense is None:
            return T[0].numpy()
        p_fine, n_fine, f_fine = ps[-1], ns[-1], fs[-1]
        plan_src = (torch.from_numpy(np.asarray(scan["planarity"], np.float32))[None][:, i_fine] if "planarity" in scan
                    else torch.ones(1, p_fine.shape[1]))
        c2 = (lp.robust_kernel * self.threshold.sigma) ** 2
        bound = gate * (1.0 + 1e-6)
        for it in range(K):
            ps_w, ns_w = transform(T, p_fine), rotate(T, n_fine)
            dist, q, n_q, plan_q = self._map_matches(ps_w, T_world_prev, bound)
            w = net.dense(f_fine, ps_w, ns_w, q, n_q, plan_src, plan_q, min(it, Kt - 1) / max(1, Kt))
            w_solve = w * plan_q * (dist <= gate).to(w.dtype)
            if c2 > 0:
                r2 = ((q - ps_w) * n_q).sum(-1) ** 2
                w_solve = w_solve * (c2 / (c2 + r2)) ** 2
            dT = solve_point_to_plane(ps_w, q, n_q, w_solve, p.damping, 1)
            T = dT @ T
            if bool(_small(dT, p.dense_tol_m, p.dense_tol_rad).all()):
                break
        return T[0].numpy()

    @torch.no_grad()
    def _icp(self, scan: dict, T_world_prev: np.ndarray, gate: float) -> np.ndarray:
        """Point-to-plane ICP of the scan's sample against the map: the project's solver, unit weights
        times the target's planarity and the gate (no learned weight)."""
        src = torch.from_numpy(np.asarray(scan["xyz"], np.float32))[None]
        T = torch.from_numpy(self.T_last.copy())[None]
        for _ in range(ICP_ITERATIONS):
            pw = transform(T, src)
            dist, q, n_q, plan_q = self._map_matches(pw, T_world_prev, gate)
            ok = torch.isfinite(dist)
            if int(ok.sum()) < 6:
                break
            dT = point_to_plane_step(pw, q, n_q, (plan_q * ok).double())
            T = dT @ T
            c = float(np.clip((np.trace(dT[0, :3, :3].numpy()) - 1.0) / 2.0, -1.0, 1.0))
            if float(dT[0, :3, 3].norm()) < ICP_TOL_M and np.arccos(c) < ICP_TOL_RAD:
                break
        return T[0].numpy()


def run_local_map(model: OdometryNet | None, scans, params: LocalMapConfig, max_range_m: float = 60.0,
                  method: str = "net", progress=None, clock: Callable[[], float] = time.perf_counter,
                  ) -> tuple[np.ndarray, LocalMapOdometry]:
    """``T_world_lidar [n, 4, 4]`` of prepared scans (an iterable of ``ScanCache`` dicts) and the odometry
    (its map, gates and timings). ``progress(i, n_done_seconds)`` after each scan, when given."""
    odo = LocalMapOdometry(model, params, max_range_m, method, clock=clock)
    t0 = time.perf_counter()
    for i, scan in enumerate(scans):
        odo.register(scan)
        if progress is not None:
            progress(i + 1, time.perf_counter() - t0)
    return np.stack(odo.poses) if odo.poses else np.zeros((0, 4, 4)), odo


def predict_sequence_local_map(
    model: OdometryNet | None,
    meta: dict,
    root: str | Path,
    sequence_id: str,
    params: LocalMapConfig | dict | None = None,
    cache_root: str | Path | None = None,
    point_columns: int = 4,
    method: str = "net",
    base_preprocess: dict | None = None,
) -> np.ndarray:
    """``T_world_lidar [n_scans, 4, 4]`` of a sequence's scans (first = identity) against the local map."""
    params = params if isinstance(params, LocalMapConfig) else LocalMapConfig.from_dict(params or {})
    seq = KittiSequence(root, sequence_id, point_columns)
    frames = [int(f) for f in seq.scan_frames]
    if not frames:
        raise DataError(f"{seq.velodyne_dir}: no scans for sequence {sequence_id}")
    pp = source_params(meta, params, base_preprocess)
    cache = scan_source(pp, params, cache_root, point_columns)
    T, _ = run_local_map(model, (cache.get(root, sequence_id, f) for f in frames), params, pp.max_range_m, method)
    return T
