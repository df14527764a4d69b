"""Ego trajectories: KITTI ground-truth replay and procedural drives, placed on the terrain.

Both kinds first make a planar track (x, y, yaw per frame at the LiDAR rate); ``poses_on_terrain``
then lifts it onto the synthetic ground: z from the terrain height plus the sensor mount height,
roll and pitch from the terrain normal, yaw kept. A KITTI replay so keeps the real drive's turn
structure and speed profile (what ITSS measures) and drops its elevation, which our terrain
replaces.

KITTI replay (docs/synth.md, "Trajectories"): every pose of the real trajectory is written, at
the real 10 Hz, and scans are generated for one window of ``n_scans`` consecutive frames: the
window whose speed and yaw-rate statistics are closest to those of the whole drive
(``representative_window``), so the scanned data is a fair sample of the motion that the ITSS
features (computed on all poses) describe.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TypedDict

import numpy as np

from activelo_dist.core.se3 import se3_inverse
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

# KITTI's nominal velodyne -> camera-0 rotation: cam x = -velo y, cam y = -velo z, cam z = velo x,
# with the translation of the published calibration of sequences 00-02 (metres).
STANDARD_KITTI_TR = np.array(
    [
        [0.0, -1.0, 0.0, -0.012],
        [0.0, 0.0, -1.0, -0.054],
        [1.0, 0.0, 0.0, -0.292],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


# ---------------------------------------------------------------------------------------------
# a planar path parameterised by arc length
# ---------------------------------------------------------------------------------------------
class ArcPath:
    """A 2-D polyline resampled every ``step`` metres; positions/headings at any arc length.

    Beyond the ends the path continues straight along the end headings (objects may drive off).
    """

    def __init__(self, xy: np.ndarray, step: float = 0.5):
        xy = np.asarray(xy, dtype=np.float64)
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        xy = xy[keep]
        if len(xy) < 2:
            xy = np.vstack([xy[:1], xy[:1] + [[step, 0.0]]])
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        self.length = float(s[-1])
        n = max(2, int(np.ceil(self.length / step)) + 1)
        self.s = np.linspace(0.0, self.length, n)
        self.xy = np.stack([np.interp(self.s, s, xy[:, 0]), np.interp(self.s, s, xy[:, 1])], axis=1)
        d = np.gradient(self.xy, axis=0)
        self.yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))

    def heading(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.s, self.yaw)

    def position(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        out = np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], axis=-1)
        for end, sel in ((0, s < 0.0), (-1, s > self.length)):
            if np.any(sel):
                ds = s[sel] - self.s[end]
                h = self.yaw[end]
                out[sel] = self.xy[end] + ds[:, None] * np.array([np.cos(h), np.sin(h)])
        return out

    def offset(self, s: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        """Points ``lateral`` metres to the left of the path at arc length ``s``."""
        h = self.heading(s)
        n = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        return self.position(s) + np.asarray(lateral)[..., None] * n


def arc_length(xy: np.ndarray) -> np.ndarray:
    """Cumulative distance travelled at each frame. ``[N, 2] -> [N]``."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])


# ---------------------------------------------------------------------------------------------
# KITTI replay
# ---------------------------------------------------------------------------------------------
def kitti_lidar_poses(poses_dir: str | Path, sequence: str) -> np.ndarray:
    """Ground-truth poses of KITTI ``sequence`` in the LiDAR frame. ``-> [N, 4, 4]``.

    Uses ``<poses_dir>/../sequences/<seq>/calib.txt`` when present, else the nominal KITTI Tr.
    """
    from activelo_dist.data.kitti import cam_to_lidar, load_calib_tr, load_poses_file

    poses_dir = Path(poses_dir)
    path = poses_dir / f"{sequence}.txt"
    if not path.is_file():
        raise DataError(f"{path}: KITTI pose file not found (set --kitti-poses / data.kitti_poses to a KITTI poses folder)")
    T_cam = load_poses_file(path)
    calib = poses_dir.parent / "sequences" / sequence / "calib.txt"
    if calib.is_file():
        Tr = load_calib_tr(calib)
    else:
        logger.info("%s not found; using the nominal KITTI velodyne->camera Tr", calib)
        Tr = STANDARD_KITTI_TR
    return cam_to_lidar(T_cam, Tr)


def planar_track(T_world_lidar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x, y and heading (yaw of the LiDAR x axis) per frame. ``[N,4,4] -> [N,2], [N]``."""
    T = np.asarray(T_world_lidar)
    xy = T[:, :2, 3].copy()
    yaw = np.unwrap(np.arctan2(T[:, 1, 0], T[:, 0, 0]))
    return xy, yaw


def representative_window(xy: np.ndarray, yaw: np.ndarray, n: int, min_speed: float = 0.3) -> int:
    """Start frame of the ``n``-frame window whose motion statistics match the whole track best.

    Score of a window: sum over (speed, |yaw rate|) of |mean_w - mean| / std + |std_w - std| / std;
    only windows with mean speed >= ``min_speed`` m/frame take part (when any do).
    """
    N = len(xy)
    if n >= N:
        return 0
    v = np.linalg.norm(np.diff(xy, axis=0), axis=1)  # [N-1] m/frame
    w = np.abs(np.diff(yaw))  # [N-1] rad/frame
    k = n - 1  # steps inside a window
    score = np.zeros(N - n + 1)
    window_means: list[np.ndarray] = []  # per window: mean speed, then mean |yaw rate|
    for x in (v, w):
        c1 = np.concatenate([[0.0], np.cumsum(x)])
        c2 = np.concatenate([[0.0], np.cumsum(x * x)])
        m = (c1[k:] - c1[:-k]) / k
        sd = np.sqrt(np.maximum((c2[k:] - c2[:-k]) / k - m * m, 0.0))
        scale = max(float(x.std()), 1e-9)
        score += np.abs(m - x.mean()) / scale + np.abs(sd - x.std()) / scale
        window_means.append(m)
    moving = window_means[0] >= min_speed
    if moving.any():
        score = np.where(moving, score, np.inf)
    return int(np.argmin(score))


# ---------------------------------------------------------------------------------------------
# procedural drives
# ---------------------------------------------------------------------------------------------
class _Style(TypedDict):
    straight: tuple[float, float]  # straight length range (m)
    radius: tuple[float, float]  # turn radius range (m)
    angle: tuple[float, float]  # turn angle range (deg)
    p_turn: float  # probability of a turn after a straight


_STYLES: dict[str, _Style] = {
    #              straight (m)   turn radius (m)  turn angle (deg)  p(turn after a straight)
    "city": _Style(straight=(8.0, 60.0), radius=(7.0, 25.0), angle=(20.0, 100.0), p_turn=0.75),
    "suburban": _Style(straight=(15.0, 90.0), radius=(10.0, 45.0), angle=(15.0, 90.0), p_turn=0.6),
    "highway": _Style(straight=(80.0, 300.0), radius=(300.0, 900.0), angle=(3.0, 20.0), p_turn=0.8),
}
A_ACC, A_DEC, A_LAT = 2.0, 3.0, 2.5  # m/s^2: comfortable acceleration, braking, lateral


def procedural_path(rng: np.random.Generator, length_m: float, style: str, max_turn_deg: float,
                    ds: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """A road of straights and circular turns. ``-> xy [M, 2], curvature [M]`` every ``ds`` m."""
    p = _STYLES[style]
    curv: list[np.ndarray] = []
    total = 0.0
    while total < length_m:
        L = rng.uniform(*p["straight"])
        wiggle = rng.normal(0.0, 1.0 / 800.0)  # straights are not ruler-straight
        curv.append(np.full(max(1, int(L / ds)), wiggle))
        total += L
        if rng.uniform() < p["p_turn"] and max_turn_deg > 0:
            lo, hi = p["angle"]
            ang = np.deg2rad(rng.uniform(min(lo, max_turn_deg), min(hi, max_turn_deg)))
            radius = rng.uniform(*p["radius"])
            arc = ang * radius
            curv.append(np.full(max(1, int(arc / ds)), rng.choice([-1.0, 1.0]) / radius))
            total += arc
    kappa = np.concatenate(curv)
    heading = np.concatenate([[0.0], np.cumsum(kappa[:-1] * ds)])
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(ds * np.stack([np.cos(heading), np.sin(heading)], 1), 0)[:-1]])
    return xy, kappa


def speed_profile(rng: np.random.Generator, n_frames: int, rate_hz: float, cruise: float, stop_prob: float,
                  kappa: np.ndarray, ds: float = 0.25) -> np.ndarray:
    """Arc length per frame: target speeds changing every 2-6 s, stops, curve speed limits."""
    dt = 1.0 / rate_hz
    s = np.zeros(n_frames)
    v = cruise * rng.uniform(0.6, 1.0)
    target, t_change, t = v, rng.uniform(2.0, 6.0), 0.0
    pos = 0.0
    for f in range(n_frames):
        s[f] = pos
        t += dt
        if t >= t_change:
            if rng.uniform() < stop_prob:
                target, t_change = 0.0, t + rng.uniform(1.5, 4.0)
            else:
                target, t_change = cruise * rng.uniform(0.6, 1.25), t + rng.uniform(2.0, 6.0)
        # Curve speed limit over the next ~2 s of travel (v^2 kappa <= a_lat).
        i0 = int(pos / ds)
        i1 = min(len(kappa), i0 + max(4, int((2.0 * v + 5.0) / ds)))
        k = float(np.abs(kappa[i0:i1]).max()) if i1 > i0 else 0.0
        v_lim = np.sqrt(A_LAT / k) if k > 1e-6 else np.inf
        goal = min(target, v_lim)
        v = max(0.0, v + float(np.clip(goal - v, -A_DEC * dt, A_ACC * dt)))
        pos += v * dt
    return s


def procedural_track(rng: np.random.Generator, n_frames: int, rate_hz: float, style: str, cruise: float,
                     stop_prob: float, max_turn_deg: float, min_length_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """x, y, yaw per frame of a procedural drive. Retries (deterministically) until long enough."""
    ds = 0.25
    for attempt in range(30):
        c = cruise * (1.08**attempt)
        need = c * 1.3 * n_frames / rate_hz + 60.0
        xy_path, kappa = procedural_path(rng, need, style, max_turn_deg, ds)
        s = speed_profile(rng, n_frames, rate_hz, c, stop_prob, kappa, ds)
        if s[-1] >= min_length_m:
            break
    else:  # pragma: no cover - cannot happen with growing cruise speeds
        raise DataError(f"procedural trajectory: could not reach {min_length_m} m in {n_frames} frames")
    path = ArcPath(xy_path, step=ds)
    xy = path.position(s)
    yaw = path.heading(s)
    # A standing vehicle keeps its heading.
    return xy, yaw


# ---------------------------------------------------------------------------------------------
# onto the terrain
# ---------------------------------------------------------------------------------------------
def poses_on_terrain(xy: np.ndarray, yaw: np.ndarray, terrain, mount_height: float) -> np.ndarray:
    """``T_world_lidar [N, 4, 4]``: LiDAR x along the heading, z along the ground normal."""
    xy = np.asarray(xy, dtype=np.float64)
    h = terrain.height(xy)  # [N]
    g = terrain.gradient(xy)  # [N, 2]
    n = np.stack([-g[:, 0], -g[:, 1], np.ones(len(xy))], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    fwd = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    x = fwd - np.sum(fwd * n, axis=1, keepdims=True) * n
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(n, x)
    T = np.zeros((len(xy), 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, n
    T[:, :3, 3] = np.stack([xy[:, 0], xy[:, 1], h], axis=1) + mount_height * n
    T[:, 3, 3] = 1.0
    return T


def anchor_first(T_world_lidar: np.ndarray) -> np.ndarray:
    """Express a trajectory in the frame of its first pose (KITTI convention: pose 0 = identity)."""
    return se3_inverse(T_world_lidar[0]) @ T_world_lidar
