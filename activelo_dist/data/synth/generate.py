"""One synthetic sequence: spec -> world -> scans -> KITTI-layout files (no Ray here).

``build_world(spec)`` makes everything a sequence needs (terrain, ego poses, static scene,
traffic, snow model, sensor); ``SequenceWorld.scan(frame)`` simulates one scan in memory;
``generate_sequence(spec, out_root)`` writes the whole sequence:

    <out_root>/sequences/<id>/velodyne/NNNNNN.bin   float32 x y z reflectance (LiDAR frame)
    <out_root>/sequences/<id>/labels/NNNNNN.label   uint32 SemanticKITTI ids (110 = falling snow)
    <out_root>/sequences/<id>/calib.txt, times.txt  (Tr = identity: poses are LiDAR poses)
    <out_root>/sequences/<id>/synth.json            the spec and summary figures (completion mark)
    <out_root>/poses/<id>.txt                       every pose, first pose = identity

The sequence is written under ``<out_root>/.synth_tmp/`` first and renamed into place, the
sequence folder (holding synth.json) last, so a killed run never leaves a half sequence that
looks complete. Random streams are separate per component (terrain, trajectory, scene,
traffic; sensor and weather per frame), all derived from ``spec.seed``: sequences that differ
only in weather share geometry, trajectory and sensor noise.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from activelo_dist.data.synth.presets import SequenceSpec
from activelo_dist.data.synth.scene import (
    DYNAMIC_LABELS,
    LABELS,
    StaticWorld,
    Terrain,
    Traffic,
    build_static_world,
)
from activelo_dist.data.synth.sensor import Lidar, MeshLayer
from activelo_dist.data.synth.trajectory import (
    ArcPath,
    anchor_first,
    arc_length,
    kitti_lidar_poses,
    planar_track,
    poses_on_terrain,
    procedural_track,
    representative_window,
)
from activelo_dist.data.synth.weather import SnowModel
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

SPEC_FILE = "synth.json"
TMP_DIR = ".synth_tmp"
_STREAMS = {"terrain": 1, "trajectory": 2, "scene": 3, "traffic": 4, "sensor": 5, "weather": 6}


def _rng(seed: int, stream: str, *extra: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), _STREAMS[stream], *map(int, extra)]))


@dataclass
class SequenceWorld:
    spec: SequenceSpec
    T_world_lidar: np.ndarray  # [N, 4, 4] every pose, in the scene's world frame
    scan_frames: np.ndarray  # [M] frames that get a scan (consecutive)
    terrain: Terrain
    path: ArcPath
    static: StaticWorld
    static_layer: MeshLayer
    traffic: Traffic
    snow: SnowModel
    lidar: Lidar
    nthreads: int = 0

    @property
    def poses(self) -> np.ndarray:
        """Poses as written: relative to the first pose. ``[N, 4, 4]``."""
        return anchor_first(self.T_world_lidar)

    def dynamic_layer(self, frame: int) -> MeshLayer | None:
        near = self.T_world_lidar[frame, :2, 3]
        mesh = self.traffic.mesh(frame, near_xy=near, radius=self.spec.sensor.max_range_m + 15.0)
        return None if mesh is None else MeshLayer(*mesh)

    def scan(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Simulate the scan of ``frame``. ``-> points [M, 4] float32, labels [M] uint32``."""
        sp = self.spec.sensor
        rng_sensor = _rng(self.spec.seed, "sensor", frame)
        rng_weather = _rng(self.spec.seed, "weather", frame)
        phase = rng_sensor.uniform(0.0, np.deg2rad(sp.azimuth_res_deg)) if sp.azimuth_jitter else 0.0
        layers = [self.static_layer, self.dynamic_layer(frame)]
        hits = self.lidar.cast(layers, self.T_world_lidar[frame], phase, self.nthreads)
        return self.lidar.measure(hits, phase, self.snow, rng_sensor, rng_weather)


def _trajectory(spec: SequenceSpec, terrain: Terrain) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``-> xy [N, 2], yaw [N], scan_frames [M]``."""
    tr = spec.trajectory
    if tr.source == "kitti":
        if not tr.kitti_sequence or not tr.kitti_poses:
            raise DataError(f"sequence {spec.sequence_id}: KITTI replay needs trajectory.kitti_sequence and kitti_poses "
                            "(set --kitti-poses / data.kitti_poses)")
        xy, yaw = planar_track(kitti_lidar_poses(tr.kitti_poses, tr.kitti_sequence))
        n = min(tr.n_scans, len(xy))
        start = representative_window(xy, yaw, n)
        return xy, yaw, np.arange(start, start + n)
    rng = _rng(spec.seed, "trajectory")
    xy, yaw = procedural_track(rng, tr.n_scans, spec.sensor.rate_hz, tr.style, tr.cruise_speed_mps, tr.stop_prob,
                               tr.max_turn_deg, tr.min_length_m)
    return xy, yaw, np.arange(tr.n_scans)


def build_world(spec: SequenceSpec, nthreads: int = 0) -> SequenceWorld:
    """Everything needed to simulate the scans of ``spec`` (deterministic in ``spec.seed``)."""
    sp = spec.sensor
    terrain = Terrain(_rng(spec.seed, "terrain"), spec.scene.max_grade, spec.scene.roughness_m)
    xy, yaw, scan_frames = _trajectory(spec, terrain)
    T_world_lidar = poses_on_terrain(xy, yaw, terrain, sp.mount_height_m)
    path = ArcPath(xy, step=0.5)
    s_frames = arc_length(xy)

    # Region the scans can see, and the road corridor of every pass through it.
    margin = min(sp.max_range_m, 100.0) + 5.0
    win = xy[scan_frames]
    bounds = (win[:, 0].min() - margin, win[:, 1].min() - margin, win[:, 0].max() + margin, win[:, 1].max() + margin)
    s_all = np.arange(-margin, path.length + margin, 0.5)
    road = path.position(s_all)
    pad = 20.0
    inside = ((road[:, 0] > bounds[0] - pad) & (road[:, 0] < bounds[2] + pad)
              & (road[:, 1] > bounds[1] - pad) & (road[:, 1] < bounds[3] + pad))
    corridor = cKDTree(road[inside])
    s_range = (float(s_frames[scan_frames[0]] - margin), float(s_frames[scan_frames[-1]] + margin))

    static = build_static_world(spec.scene, path, s_range, bounds, corridor, terrain, _rng(spec.seed, "scene"),
                                snowy=spec.weather.kind == "snow")
    static_layer = MeshLayer(static.vertices, static.triangles, static.labels, static.albedo)
    # Highway traffic for highway drives (procedural style, or a fast KITTI replay such as 01).
    mean_speed = float(s_frames[-1] / max(len(s_frames) - 1, 1) * sp.rate_hz)
    highway = spec.trajectory.style == "highway" or mean_speed > 15.0
    traffic = Traffic(spec.traffic, path, terrain, s_frames, sp.rate_hz,
                      (float(s_frames[scan_frames[0]]), float(s_frames[scan_frames[-1]])), highway, _rng(spec.seed, "traffic"))
    return SequenceWorld(spec, T_world_lidar, scan_frames, terrain, path, static, static_layer, traffic,
                         SnowModel(spec.weather, sp), Lidar(sp), nthreads)


# ---------------------------------------------------------------------------------------------
# files
# ---------------------------------------------------------------------------------------------
def label_path(root: str | Path, sequence_id: str, frame: int) -> Path:
    return Path(root) / "sequences" / sequence_id / "labels" / f"{int(frame):06d}.label"


def read_labels(root: str | Path, sequence_id: str, frame: int) -> np.ndarray:
    path = label_path(root, sequence_id, frame)
    if not path.is_file():
        raise DataError(f"{path}: label file not found")
    return np.fromfile(path, dtype=np.uint32)


def read_synth_meta(root: str | Path, sequence_id: str) -> dict | None:
    path = Path(root) / "sequences" / sequence_id / SPEC_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def is_sequence_complete(out_root: str | Path, spec: SequenceSpec) -> bool:
    """True when ``out_root`` holds this exact spec's sequence, every scan and the pose file."""
    out_root = Path(out_root)
    meta = read_synth_meta(out_root, spec.sequence_id)
    if meta is None or meta.get("spec") != spec.model_dump(mode="json"):
        return False
    if not (out_root / "poses" / f"{spec.sequence_id}.txt").is_file():
        return False
    velo = out_root / "sequences" / spec.sequence_id / "velodyne"
    n = len([p for p in velo.glob("*.bin")]) if velo.is_dir() else 0
    return n == int(meta.get("stats", {}).get("n_scans", -1))


def _row(out_root: Path, spec: SequenceSpec, stats: dict) -> dict:
    from activelo_dist.data.catalog import sequence_row_from_disk

    extra = {k: stats[k] for k in ("scan_length_m", "mean_points", "snow_fraction", "dynamic_fraction",
                                   "extinction_per_m")}
    return sequence_row_from_disk(out_root, spec.sequence_id, **spec.catalog_meta(), **extra)


def generate_sequence(spec: SequenceSpec, out_root: str | Path, nthreads: int = 0, overwrite: bool = False) -> dict:
    """Write sequence ``spec`` under ``out_root`` (KITTI layout); return its catalog row.

    A sequence already complete on disk with the same spec is kept (not regenerated) unless
    ``overwrite``. ``nthreads``: open3d raycasting threads (0 = all cores; 1 inside Ray tasks).
    """
    from activelo_dist.data.kitti import write_scan, write_sequence_meta

    out_root = Path(out_root)
    sid = spec.sequence_id
    if not overwrite and is_sequence_complete(out_root, spec):
        logger.info("%s: complete on disk, kept", sid)
        meta = read_synth_meta(out_root, sid)
        if meta is None:  # removed or damaged since the completeness check
            raise DataError(f"{out_root / 'sequences' / sid / SPEC_FILE}: unreadable right after it was found complete")
        return _row(out_root, spec, meta["stats"])

    world = build_world(spec, nthreads=nthreads)
    tmp_root = out_root / TMP_DIR / f"{sid}-{uuid.uuid4().hex[:8]}"
    try:
        poses = world.poses
        write_sequence_meta(tmp_root, sid, poses, times=None, Tr=None, rate_hz=spec.sensor.rate_hz)
        n_pts = n_snow = n_dyn = 0
        for f in world.scan_frames:
            pts, lab = world.scan(int(f))
            if len(pts) == 0:
                raise DataError(f"sequence {sid}, frame {int(f)}: the simulated scan has no points "
                                f"(sensor {spec.sensor.name}, weather {spec.weather.kind} {spec.weather.rate} mm/h)")
            write_scan(tmp_root, sid, int(f), pts)
            if spec.write_labels:
                lp = label_path(tmp_root, sid, int(f))
                lp.parent.mkdir(parents=True, exist_ok=True)
                lab.astype(np.uint32).tofile(lp)
            n_pts += len(pts)
            n_snow += int((lab == LABELS["snow"]).sum())
            n_dyn += int(np.isin(lab, DYNAMIC_LABELS).sum())
        sf = world.scan_frames
        xy = world.T_world_lidar[:, :2, 3]
        stats = {
            "n_scans": int(len(sf)),
            "n_frames": int(len(poses)),
            "first_scan_frame": int(sf[0]),
            "last_scan_frame": int(sf[-1]),
            "scan_length_m": float(np.linalg.norm(np.diff(world.T_world_lidar[sf, :3, 3], axis=0), axis=1).sum()),
            "length_m": float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()),
            "mean_points": float(n_pts / len(sf)),
            "snow_fraction": float(n_snow / max(n_pts, 1)),
            "dynamic_fraction": float(n_dyn / max(n_pts, 1)),
            "extinction_per_m": float(world.snow.alpha),
            "visibility_m": float(min(world.snow.visibility_m, 1e9)),
            "static_triangles": int(len(world.static.triangles)),
            "static_objects": int(world.static.n_objects),
        }
        meta = {"spec": spec.model_dump(mode="json"), "stats": stats}
        (tmp_root / "sequences" / sid / SPEC_FILE).write_text(json.dumps(meta, indent=1, sort_keys=True))

        # Commit: pose file first, the sequence folder (with synth.json) last.
        final_seq = out_root / "sequences" / sid
        (out_root / "poses").mkdir(parents=True, exist_ok=True)
        (out_root / "sequences").mkdir(parents=True, exist_ok=True)
        if final_seq.exists():
            trash = tmp_root.with_name(tmp_root.name + "-old")
            os.replace(final_seq, trash)
            shutil.rmtree(trash, ignore_errors=True)
        os.replace(tmp_root / "poses" / f"{sid}.txt", out_root / "poses" / f"{sid}.txt")
        os.replace(tmp_root / "sequences" / sid, final_seq)
    finally:
        shutil.rmtree(tmp_root, ignore_errors=True)
    logger.info("%s: %d scans, %.0f points/scan, snow %.1f%%, dynamic %.1f%%", sid, stats["n_scans"],
                stats["mean_points"], 100 * stats["snow_fraction"], 100 * stats["dynamic_fraction"])
    return _row(out_root, spec, stats)
