"""Classical LiDAR odometry baselines, evaluated under the same protocol as the net.

The paper compares against ICP point-to-point, ICP point-to-plane and VGICP (Tables II-IV);
KISS-ICP is added as a modern classical reference. All run sequentially over the scans of a
sequence and return ``T_world_lidar [n_scans, 4, 4]`` with the first pose the identity:

- ``icp-po2po`` / ``icp-po2pl``: open3d frame-to-frame ICP on voxel-downsampled clouds
  (0.3 m voxels, normals from a hybrid radius/k-NN search), initialised with the previous
  relative motion (constant velocity).
- ``vgicp``: small_gicp voxelised GICP, frame-to-frame, same constant-velocity initialisation.
- ``kiss-icp``: the KISS-ICP pipeline with its own local map and motion model; scans are fed in
  order and its poses are taken as they are.

Frame-to-frame registration estimates ``T_prev_curr`` (points of the current scan into the
previous scan's frame) and chains it: ``T_world_curr = T_world_prev @ T_prev_curr``.
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from activelo_dist.data.kitti import KittiSequence
from activelo_dist.errors import ConfigError, DataError

logger = logging.getLogger(__name__)


def crop_range(points: np.ndarray, min_range_m: float = 0.0, max_range_m: float = 0.0) -> np.ndarray:
    """``[M, C] -> [M', 3] float64`` xyz within ``[min_range_m, max_range_m]`` (0 max = no cap)."""
    xyz = np.asarray(points)[:, :3].astype(np.float64)
    if min_range_m <= 0 and max_range_m <= 0:
        return xyz
    r = np.linalg.norm(xyz, axis=1)
    keep = r >= min_range_m
    if max_range_m > 0:
        keep &= r <= max_range_m
    return xyz[keep]


class Odometry(ABC):
    """Base: feed scans in order, get ``T_world_lidar`` per scan (first = identity)."""

    name = "odometry"

    @abstractmethod
    def reset(self) -> None:
        """Forget every scan seen so far."""

    @abstractmethod
    def register_frame(self, points: np.ndarray, frame: int | None = None) -> np.ndarray:
        """Register the next scan ``[M, C]``; returns its pose ``T_world_lidar [4, 4]``."""

    def run(self, scans: Iterable[tuple[int, np.ndarray]] | Iterable[np.ndarray]) -> np.ndarray:
        """Poses of every scan, in order. Items are ``(frame, points)`` or plain ``points``."""
        self.reset()
        poses = []
        for i, item in enumerate(scans):
            frame, points = item if isinstance(item, tuple) else (i, item)
            poses.append(self.register_frame(points, frame))
        return np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)


class FrameToFrame(Odometry):
    """Sequential pairwise registration with a constant-velocity initial guess."""

    def __init__(self, min_range_m: float = 0.0, max_range_m: float = 0.0, constant_velocity: bool = True,
                 min_points: int = 20):
        self.min_range_m = float(min_range_m)
        self.max_range_m = float(max_range_m)
        self.constant_velocity = bool(constant_velocity)
        self.min_points = int(min_points)
        self.reset()

    def reset(self) -> None:
        self._prev = None
        self._T_world_prev = np.eye(4)
        self._T_prev_curr_last = np.eye(4)

    # -- stage hooks -----------------------------------------------------------------------
    @abstractmethod
    def prepare(self, xyz: np.ndarray):
        """Downsample / normals / index one scan; the result is kept as the next target."""

    @abstractmethod
    def align(self, source, target, init_T_target_source: np.ndarray) -> np.ndarray:
        """``T_target_source [4, 4]`` mapping source points into the target frame."""

    def register_frame(self, points: np.ndarray, frame: int | None = None) -> np.ndarray:
        xyz = crop_range(points, self.min_range_m, self.max_range_m)
        if len(xyz) < self.min_points:
            raise DataError(
                f"{self.name}: frame {frame}: {len(xyz)} points left after the range crop "
                f"[{self.min_range_m}, {self.max_range_m or 'inf'}] m, need at least {self.min_points}"
            )
        curr = self.prepare(xyz)
        if self._prev is None:  # first scan: the world frame
            self._prev = curr
            self._T_world_prev = np.eye(4)
            return self._T_world_prev.copy()
        init = self._T_prev_curr_last if self.constant_velocity else np.eye(4)
        T_prev_curr = np.asarray(self.align(curr, self._prev, init), dtype=np.float64)
        if not np.all(np.isfinite(T_prev_curr)):
            raise DataError(f"{self.name}: frame {frame}: registration returned a non-finite transform")
        self._T_prev_curr_last = T_prev_curr
        self._T_world_prev = self._T_world_prev @ T_prev_curr
        self._prev = curr
        return self._T_world_prev.copy()


class Open3dICP(FrameToFrame):
    """open3d ``registration_icp``: point-to-point or point-to-plane (target normals)."""

    name = "icp"

    def __init__(self, point_to_plane: bool, voxel_size_m: float = 0.3, max_correspondence_m: float = 1.0,
                 normal_radius_m: float = 1.0, normal_max_nn: int = 30, max_iterations: int = 100,
                 min_range_m: float = 0.0, max_range_m: float = 0.0, constant_velocity: bool = True):
        super().__init__(min_range_m, max_range_m, constant_velocity)
        self.point_to_plane = bool(point_to_plane)
        self.voxel_size_m = float(voxel_size_m)
        self.max_correspondence_m = float(max_correspondence_m)
        self.normal_radius_m = float(normal_radius_m)
        self.normal_max_nn = int(normal_max_nn)
        self.max_iterations = int(max_iterations)

    def prepare(self, xyz: np.ndarray):
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        pc = pc.voxel_down_sample(self.voxel_size_m)
        if self.point_to_plane:
            pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=self.normal_radius_m,
                                                                      max_nn=self.normal_max_nn))
        return pc

    def align(self, source, target, init_T_target_source: np.ndarray) -> np.ndarray:
        import open3d as o3d

        reg = o3d.pipelines.registration
        estimation = (reg.TransformationEstimationPointToPlane() if self.point_to_plane
                      else reg.TransformationEstimationPointToPoint())
        result = reg.registration_icp(source, target, self.max_correspondence_m, init_T_target_source, estimation,
                                      reg.ICPConvergenceCriteria(max_iteration=self.max_iterations))
        return np.asarray(result.transformation)


class IcpPointToPoint(Open3dICP):
    name = "icp-po2po"

    def __init__(self, **kwargs):
        super().__init__(point_to_plane=False, **kwargs)


class IcpPointToPlane(Open3dICP):
    name = "icp-po2pl"

    def __init__(self, **kwargs):
        super().__init__(point_to_plane=True, **kwargs)


class VGICP(FrameToFrame):
    """small_gicp voxelised GICP (Koide et al., ICRA 2021), frame to frame."""

    name = "vgicp"

    def __init__(self, downsampling_m: float = 0.25, voxel_resolution_m: float = 1.0,
                 max_correspondence_m: float = 1.0, num_neighbors: int = 20, max_iterations: int = 20,
                 num_threads: int = 1, min_range_m: float = 0.0, max_range_m: float = 0.0,
                 constant_velocity: bool = True):
        super().__init__(min_range_m, max_range_m, constant_velocity)
        self.downsampling_m = float(downsampling_m)
        self.voxel_resolution_m = float(voxel_resolution_m)
        self.max_correspondence_m = float(max_correspondence_m)
        self.num_neighbors = int(num_neighbors)
        self.max_iterations = int(max_iterations)
        self.num_threads = int(num_threads)

    def prepare(self, xyz: np.ndarray):
        import small_gicp

        cloud, _tree = small_gicp.preprocess_points(xyz, downsampling_resolution=self.downsampling_m,
                                                    num_neighbors=self.num_neighbors, num_threads=self.num_threads)
        voxelmap = small_gicp.GaussianVoxelMap(self.voxel_resolution_m)
        voxelmap.insert(cloud)
        return cloud, voxelmap

    def align(self, source, target, init_T_target_source: np.ndarray) -> np.ndarray:
        import small_gicp

        result = small_gicp.align(target[1], source[0], init_T_target_source,
                                  max_correspondence_distance=self.max_correspondence_m,
                                  num_threads=self.num_threads, max_iterations=self.max_iterations)
        return np.asarray(result.T_target_source)


class KissICPOdometry(Odometry):
    """KISS-ICP (Vizzo et al., RA-L 2023) as its own odometry pipeline (local map, adaptive threshold).

    KITTI odometry scans are already motion-compensated and the .bin files carry no per-point
    time, so deskewing is off. KISS-ICP 1.3's config has no frame-rate field: its constant-velocity
    prediction is per frame and ``min_motion_th`` is metres per frame, which at the 10 Hz of our
    data means 1 m/s. ``correct_kitti_scan`` applies KISS-ICP's 0.22° elevation fix for real
    HDL-64 KITTI scans (off by default: wrong for synthetic scans).
    """

    name = "kiss-icp"

    def __init__(self, max_range_m: float = 100.0, min_range_m: float = 0.0, voxel_size_m: float = 0.0,
                 max_points_per_voxel: int = 20, initial_threshold_m: float = 2.0, min_motion_th_m: float = 0.1,
                 correct_kitti_scan: bool = False, num_threads: int = 1):
        self.max_range_m = float(max_range_m)
        self.min_range_m = float(min_range_m)
        # KISS-ICP's own default: voxel = max_range / 100 (1 m at 100 m range).
        self.voxel_size_m = float(voxel_size_m) if voxel_size_m > 0 else self.max_range_m / 100.0
        self.max_points_per_voxel = int(max_points_per_voxel)
        self.initial_threshold_m = float(initial_threshold_m)
        self.min_motion_th_m = float(min_motion_th_m)
        self.correct_kitti_scan = bool(correct_kitti_scan)
        self.num_threads = int(num_threads)
        self.reset()

    def kiss_config(self):
        from kiss_icp.config import KISSConfig

        cfg = KISSConfig()
        cfg.data.max_range = self.max_range_m
        cfg.data.min_range = self.min_range_m
        cfg.data.deskew = False  # no per-point time in the .bin files; KITTI scans are motion-compensated
        cfg.mapping.voxel_size = self.voxel_size_m
        cfg.mapping.max_points_per_voxel = self.max_points_per_voxel
        cfg.adaptive_threshold.initial_threshold = self.initial_threshold_m
        cfg.adaptive_threshold.min_motion_th = self.min_motion_th_m
        cfg.registration.max_num_threads = self.num_threads
        return cfg

    def reset(self) -> None:
        from kiss_icp.kiss_icp import KissICP

        self._kiss = KissICP(self.kiss_config())

    def register_frame(self, points: np.ndarray, frame: int | None = None) -> np.ndarray:
        xyz = np.asarray(points)[:, :3].astype(np.float64)
        if self.correct_kitti_scan:
            # KISS-ICP's KITTI vertical-angle correction is public only inside its KITTI dataset
            # reader (``KITTIOdometryDataset.read_point_cloud``, which wants the whole folder and
            # reads the files itself); for points in hand its own readers call this private binding,
            # as here. tests/test_private_apis.py pins its name and its result.
            from kiss_icp.pybind import kiss_icp_pybind

            xyz = np.asarray(kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(xyz)))
        timestamps = np.zeros(0)
        self._kiss.register_frame(xyz, timestamps)
        return np.array(self._kiss.last_pose, dtype=np.float64)


# Registry: the CLI validates --method against these keys.
BASELINES: dict[str, type[Odometry]] = {
    "icp-po2po": IcpPointToPoint,
    "icp-po2pl": IcpPointToPlane,
    "kiss-icp": KissICPOdometry,
    "vgicp": VGICP,
}


def baseline_params(method: str, bl) -> dict:
    """Plain constructor arguments of ``method`` from the ``baselines`` config section."""
    check_method(method)
    if method in ("icp-po2po", "icp-po2pl"):
        return {
            "voxel_size_m": bl.icp_voxel_m,
            "max_correspondence_m": bl.icp_max_correspondence_m,
            "normal_radius_m": bl.icp_normal_radius_m,
            "normal_max_nn": bl.icp_normal_max_nn,
            "max_iterations": bl.icp_max_iterations,
            "min_range_m": bl.min_range_m,
            "max_range_m": bl.max_range_m,
        }
    if method == "vgicp":
        return {
            "downsampling_m": bl.vgicp_downsampling_m,
            "voxel_resolution_m": bl.vgicp_voxel_resolution_m,
            "max_correspondence_m": bl.vgicp_max_correspondence_m,
            "num_neighbors": bl.vgicp_num_neighbors,
            "max_iterations": bl.vgicp_max_iterations,
            "min_range_m": bl.min_range_m,
            "max_range_m": bl.max_range_m,
        }
    return {
        "max_range_m": bl.kiss_max_range_m,
        "min_range_m": bl.kiss_min_range_m,
        "voxel_size_m": bl.kiss_voxel_size_m,
        "correct_kitti_scan": bl.kiss_correct_kitti_scan,
    }


def check_method(method: str) -> None:
    if method not in BASELINES:
        raise ConfigError(f"unknown baseline method {method!r}; expected one of {sorted(BASELINES)}")


def get_baseline(method: str, params: dict | None = None) -> Odometry:
    """Build the registered baseline with plain arguments."""
    check_method(method)
    return BASELINES[method](**(params or {}))


def run_baseline_sequence(method: str, params: dict | None, root: str | Path, sequence_id: str,
                          point_columns: int = 4) -> np.ndarray:
    """Poses ``T_world_lidar [n_scans, 4, 4]`` of one sequence's scans (first = identity).

    The scans are read one at a time in frame order; frames without a scan are skipped, so a
    gap makes the baseline register across it (as the evaluation compares the same frames).
    """
    seq = KittiSequence(root, sequence_id, point_columns)
    if seq.n_scans == 0:
        raise DataError(f"{seq.velodyne_dir}: sequence {sequence_id} has no scans")
    odom = get_baseline(method, params)
    try:
        return odom.run(seq.iter_scans())
    except DataError as exc:
        raise DataError(f"sequence {sequence_id} ({seq.seq_dir}): {exc}") from None
