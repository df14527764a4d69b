"""KITTI odometry metrics: drift over 100…800 m segments and per-pair relative pose error.

Pure numpy. The drift follows the KITTI devkit (``evaluate_odometry.cpp``) step by step:

1. ``trajectory_distances``: cumulative path length of the ground truth.
2. for every ``first_frame`` in ``0, step, 2·step, …`` and every segment length ``len``:
   ``last_frame`` = first frame whose distance exceeds ``dist[first] + len`` (strictly, as the
   devkit's ``lastFrameFromSegmentLength``); segments that run past the end are skipped.
3. error of the segment's relative pose ``E = inv(inv(P_f) P_l) · inv(G_f) G_l`` (P estimate,
   G ground truth); ``t_err = ||t(E)|| / len`` and ``r_err = angle(E) / len``.
4. average ``t_err`` and ``r_err`` over all segments (of one sequence, or pooled over all
   segments of all sequences of a group, as the devkit pools its result).

Reported as the paper's tables do: ``t_rel`` in percent, ``r_rel`` in degrees per 100 m.

The per-pair relative pose error (RPE) compares consecutive relative poses
``E_i = inv(G_i^{-1} G_{i+1}) · P_i^{-1} P_{i+1}``: ``||t(E_i)||`` in metres, ``angle(E_i)`` in
degrees. It is defined for any sequence with two poses, so it also covers sequences shorter than
the shortest segment (100 m), where the drift is undefined.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from activelo_dist.core.se3 import relative_poses, se3_inverse

KITTI_LENGTHS_M: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
KITTI_STEP_FRAMES = 10


def _check_pair(T_gt: np.ndarray, T_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T_gt = np.asarray(T_gt, dtype=np.float64)
    T_est = np.asarray(T_est, dtype=np.float64)
    if T_gt.ndim != 3 or T_gt.shape[1:] != (4, 4):
        raise ValueError(f"ground truth poses: expected shape [N, 4, 4], found {T_gt.shape}")
    if T_est.shape != T_gt.shape:
        raise ValueError(f"estimated poses: expected shape {T_gt.shape} (as the ground truth), found {T_est.shape}")
    return T_gt, T_est


def rotation_error_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle [rad] of rotations ``[..., 3, 3]``: the devkit's ``acos((tr R - 1) / 2)``.

    Computed as ``atan2(|axis part|, cos part)``, equal in exact arithmetic but without the
    ``sqrt(eps)`` floor of ``acos`` near 1, so that tiny rotation errors stay accurate.
    """
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    s = 0.5 * np.linalg.norm(v, axis=-1)
    return np.arctan2(s, c)


def trajectory_distances(T_world: np.ndarray) -> np.ndarray:
    """Cumulative path length along the positions. ``[N, 4, 4] -> [N]``, ``dist[0] = 0``."""
    t = np.asarray(T_world, dtype=np.float64)[:, :3, 3]
    steps = np.linalg.norm(np.diff(t, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def last_frames_from_segment_length(dist: np.ndarray, first_frames: np.ndarray, length: float) -> np.ndarray:
    """For each first frame, the first frame ``i`` with ``dist[i] > dist[first] + length``; -1 if none.

    Vectorised form of the devkit's ``lastFrameFromSegmentLength``.
    """
    idx = np.searchsorted(dist, dist[first_frames] + length, side="right")
    return np.where(idx < len(dist), idx, -1)


@dataclass
class SegmentErrors:
    """Errors of every evaluated segment of one sequence (or several, concatenated)."""

    first_frame: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # [K]
    last_frame: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # [K]
    length_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [K]
    t_err: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [K] metres per metre
    r_err: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [K] radians per metre

    def __len__(self) -> int:
        return int(len(self.t_err))

    @staticmethod
    def concatenate(parts: list[SegmentErrors]) -> SegmentErrors:
        if not parts:
            return SegmentErrors()
        return SegmentErrors(
            first_frame=np.concatenate([p.first_frame for p in parts]),
            last_frame=np.concatenate([p.last_frame for p in parts]),
            length_m=np.concatenate([p.length_m for p in parts]),
            t_err=np.concatenate([p.t_err for p in parts]),
            r_err=np.concatenate([p.r_err for p in parts]),
        )


def segment_errors(
    T_gt: np.ndarray,
    T_est: np.ndarray,
    lengths_m: tuple[float, ...] | list[float] = KITTI_LENGTHS_M,
    step_frames: int = KITTI_STEP_FRAMES,
) -> SegmentErrors:
    """The devkit's ``calcSequenceErrors``: errors of all segments of one sequence.

    ``T_gt``, ``T_est``: ``[N, 4, 4]`` poses of the same frames in one world each (the two
    worlds need not coincide: only relative poses within each trajectory are compared).
    """
    T_gt, T_est = _check_pair(T_gt, T_est)
    if step_frames < 1:
        raise ValueError(f"step_frames must be >= 1, found {step_frames}")
    dist = trajectory_distances(T_gt)  # step 1
    first = np.arange(0, len(T_gt), step_frames, dtype=np.int64)
    firsts, lasts, lens = [], [], []
    for length in lengths_m:  # step 2
        last = last_frames_from_segment_length(dist, first, float(length))
        ok = last >= 0
        firsts.append(first[ok])
        lasts.append(last[ok])
        lens.append(np.full(int(ok.sum()), float(length)))
    f = np.concatenate(firsts) if firsts else np.zeros(0, dtype=np.int64)
    last = np.concatenate(lasts) if lasts else np.zeros(0, dtype=np.int64)
    ln = np.concatenate(lens) if lens else np.zeros(0)
    # Keep the devkit's order (first frame outer loop, length inner loop).
    order = np.lexsort((ln, f))
    f, last, ln = f[order], last[order], ln[order]
    if len(f) == 0:
        return SegmentErrors()
    # step 3: E = inv(delta_est) · delta_gt
    delta_gt = se3_inverse(T_gt[f]) @ T_gt[last]  # [K, 4, 4]
    delta_est = se3_inverse(T_est[f]) @ T_est[last]  # [K, 4, 4]
    E = se3_inverse(delta_est) @ delta_gt  # [K, 4, 4]
    t_err = np.linalg.norm(E[:, :3, 3], axis=1) / ln
    r_err = rotation_error_angle(E[:, :3, :3]) / ln
    return SegmentErrors(first_frame=f, last_frame=last, length_m=ln, t_err=t_err, r_err=r_err)


def drift(errors: SegmentErrors) -> tuple[float | None, float | None]:
    """Step 4: ``(t_rel [%], r_rel [deg / 100 m])`` averaged over all segments; ``(None, None)`` if none."""
    if len(errors) == 0:
        return None, None
    t_rel = float(np.mean(errors.t_err) * 100.0)
    r_rel = float(np.rad2deg(np.mean(errors.r_err)) * 100.0)
    return t_rel, r_rel


def pair_errors(T_gt: np.ndarray, T_est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per consecutive pair: translation error [m] and rotation error [deg]. ``[N-1]`` each."""
    T_gt, T_est = _check_pair(T_gt, T_est)
    if len(T_gt) < 2:
        return np.zeros(0), np.zeros(0)
    E = se3_inverse(relative_poses(T_gt)) @ relative_poses(T_est)  # [N-1, 4, 4]
    return np.linalg.norm(E[:, :3, 3], axis=1), np.rad2deg(rotation_error_angle(E[:, :3, :3]))


@dataclass
class SequenceErrors:
    """Everything needed to report one sequence and to pool it into a group."""

    segments: SegmentErrors
    pair_t_m: np.ndarray  # [N-1]
    pair_r_deg: np.ndarray  # [N-1]
    length_m: float  # ground-truth path length of the evaluated frames

    def summary(self) -> dict:
        return summarize([self])


def sequence_errors(
    T_gt: np.ndarray,
    T_est: np.ndarray,
    lengths_m: tuple[float, ...] | list[float] = KITTI_LENGTHS_M,
    step_frames: int = KITTI_STEP_FRAMES,
    T_gt_pairs: np.ndarray | None = None,
    T_est_pairs: np.ndarray | None = None,
) -> SequenceErrors:
    """Segment errors of ``(T_gt, T_est)`` and pair errors of ``(T_gt_pairs, T_est_pairs)``.

    The pair poses default to the same trajectories; pass them separately to compute the drift
    in one frame convention (e.g. KITTI's camera frame, as the devkit) and the per-pair error in
    another (the LiDAR frame).
    """
    segs = segment_errors(T_gt, T_est, lengths_m, step_frames)
    pg = T_gt if T_gt_pairs is None else T_gt_pairs
    pe = T_est if T_est_pairs is None else T_est_pairs
    pt, pr = pair_errors(pg, pe)
    # The length is that of the pair trajectory (the sensor's path, e.g. the LiDAR's).
    return SequenceErrors(segments=segs, pair_t_m=pt, pair_r_deg=pr, length_m=float(trajectory_distances(pg)[-1]))


def summarize(parts: list[SequenceErrors]) -> dict:
    """Pool sequences (all their segments and pairs) into one row of the tables.

    Keys: ``t_rel`` (%), ``r_rel`` (°/100 m) or None without segments, ``n_segments``,
    ``rpe_t`` [m], ``rpe_r`` [deg] (mean per-pair errors, None without pairs), ``n_pairs``,
    ``length_m`` (sum of the ground-truth path lengths).
    """
    segs = SegmentErrors.concatenate([p.segments for p in parts])
    t_rel, r_rel = drift(segs)
    pt = np.concatenate([p.pair_t_m for p in parts]) if parts else np.zeros(0)
    pr = np.concatenate([p.pair_r_deg for p in parts]) if parts else np.zeros(0)
    return {
        "t_rel": t_rel,
        "r_rel": r_rel,
        "n_segments": len(segs),
        "rpe_t": float(pt.mean()) if len(pt) else None,
        "rpe_r": float(pr.mean()) if len(pr) else None,
        "n_pairs": int(len(pt)),
        "length_m": float(sum(p.length_m for p in parts)),
    }


def average_rows(rows: list[dict], keys: tuple[str, ...] = ("t_rel", "r_rel", "rpe_t", "rpe_r")) -> dict:
    """The paper's "Avg" column: plain mean of the group values, per key, over the groups where defined."""
    out: dict = {}
    for k in keys:
        vals = [r[k] for r in rows if r.get(k) is not None]
        out[k] = float(np.mean(vals)) if vals else None
    out["n_groups"] = len(rows)
    return out
