"""ITSS sequence representation: trajectory nodes and edges, their features, the outlier
proportion of the scans and the pool-level diversity scores (paper Sec. "Initial Training Set
Selection Strategy", Eq. 1-9).

Pure numpy/scipy. Reads nothing from disk: the caller passes positions (``[N, 3]``, the
translations of ``T_world_lidar``) and point clouds; ``activelo_dist.data.features_io`` does the
file side.

Step by step (``trajectory_features`` reads in this order):

1. ``gated_arc_length``: cumulative arc length along the poses, counting a step only once the
   vehicle has moved ``stop_gate_m`` from the last counted position, so GPS-like jitter while
   the vehicle stands still adds neither length nor heading noise.
2. ``resample_by_arc_length``: the path at uniform arc-length spacing ``resample_step_m``
   (speed and stops no longer matter for the geometry).
3. ``heading_change``: at each resampled point the angle between the chord of the previous
   ``window_m / 2`` metres and the chord of the next ``window_m / 2`` metres (3-D, so the result
   is invariant to any rigid transform; chords of metres average out centimetre noise).
4. ``detect_nodes``: points whose heading change exceeds ``turn_threshold_deg`` are candidates;
   greedy non-maximum suppression keeps the strongest and drops every other candidate within
   ``nms_radius_m`` of arc length (this also merges nearby nodes); each kept point maps back to
   the frame nearest in arc length. The first and last frames are always nodes.
5. Node features (Eq. 1-2), edge features (Eq. 3-5), importance term (Eq. 9, per sequence).

Default parameters and why (``TrajectoryParams``):

- ``resample_step_m = 1.0``: node positions are resolved to ±0.5 m, two orders of magnitude below
  the length of an edge; cheap (a 4 km sequence is 4k samples).
- ``window_m = 20.0``: an urban 90° turn (radius 6-15 m) spans 10-25 m of arc, so a 20 m window
  sees nearly the whole heading change at the apex; 10 m chords turn a few centimetres of
  position noise into < 0.5° of heading noise.
- ``turn_threshold_deg = 30.0``: far above lane changes (3.5 m lateral over ≥ 30 m: < 15° between
  the two chords) and highway bends (radius ≥ 500 m: ~2° over 20 m), far below an intersection
  turn (≥ 60° within the window). Bends tighter than a radius of ~40 m become nodes.
- ``nms_radius_m = 20.0`` (= the window): two turns closer than one window cannot be told apart
  by the heading signal, so they are one node; every inner edge is then at least this long.
- ``stop_gate_m = 0.2``: well above RTK/SLAM ground-truth jitter (1-2 cm per frame) and below
  the 0.3-0.5 m per frame a car covers at low urban speed at 10 Hz, so moving frames all count.

Deviations from the paper's formulas, on purpose:

- Eq. 1 multiplies ``arccos(·)`` by ``π/180``, a units slip (arccos already returns radians; the
  factor would turn radians into nonsense). We use radians throughout: ``θ = arccos(·)``, in
  [0, π]; computed as ``atan2(|a×b|, a·b)``, which is the same angle without arccos' loss of
  precision near 0 and π.
- Eq. 3 divides the edge length by ``(j - i + 1) / r``, the frame count over the rate; the time
  spent on an edge from frame i to frame j is ``(j - i) / r`` (j - i intervals). We use the
  elapsed time, so a constant-speed trajectory gives that speed exactly on every edge.
- Eq. 3's length ``Σ ||p_f - p_{f+1}||`` is taken on the gated path (step 1); on a trajectory
  whose every step exceeds ``stop_gate_m`` the two are identical.
- Eq. 9 sums the lengths of edges k = 1..m-1 (dropping the first edge), most likely a typo for
  the whole trajectory; we use the total length of all m edges.
- Eq. 6 is ambiguous about which cloud is searched; ``pair_outliers`` defines it: transform
  Q_i by the true relative pose into frame i+1 and count points whose nearest neighbour in
  Q_{i+1} is farther than ε.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from activelo_dist.core.se3 import se3_inverse, transform_points
from activelo_dist.core.trajectory_params import TrajectoryParams

logger = logging.getLogger(__name__)


@dataclass
class TrajectoryFeatures:
    """Per-sequence trajectory quantities. Angles in radians, lengths in m, speeds in m/s."""

    n_frames: int
    node_frames: np.ndarray  # [m+1] int, first and last frame included
    theta: np.ndarray  # [m-1] turning angle at each inner node (Eq. 1), rad
    edge_length: np.ndarray  # [m] (Eq. 3), m
    edge_speed: np.ndarray  # [m] (Eq. 3), m/s
    theta_mean: float  # Eq. 2
    theta_std: float  # Eq. 2
    l_mean: float  # Eq. 5
    l_std: float  # Eq. 5
    v_mean: float  # Eq. 4
    v_std: float  # Eq. 4
    turn_speed_sum: float  # Σ_k |v_{k-1,k} - v_{k,k+1}| θ_k, first term of Eq. 9 (rad·m/s)
    length_m: float  # Σ_k l_k, numerator of the second term of Eq. 9
    params: TrajectoryParams = field(default_factory=TrajectoryParams)

    @property
    def n_nodes(self) -> int:
        return int(len(self.node_frames))

    @property
    def n_inner_nodes(self) -> int:
        return int(len(self.theta))

    def as_row(self) -> dict:
        """Flat dict of plain Python values (lists for the per-node/per-edge arrays)."""
        return {
            "n_frames": int(self.n_frames),
            "n_nodes": self.n_nodes,
            "n_inner_nodes": self.n_inner_nodes,
            "node_frames": [int(f) for f in self.node_frames],
            "theta": [float(t) for t in self.theta],
            "edge_length": [float(x) for x in self.edge_length],
            "edge_speed": [float(x) for x in self.edge_speed],
            "theta_mean": float(self.theta_mean),
            "theta_std": float(self.theta_std),
            "l_mean": float(self.l_mean),
            "l_std": float(self.l_std),
            "v_mean": float(self.v_mean),
            "v_std": float(self.v_std),
            "turn_speed_sum": float(self.turn_speed_sum),
            "length_m": float(self.length_m),
        }


# ---------------------------------------------------------------------------------------------
# 1-2. Arc length and resampling
# ---------------------------------------------------------------------------------------------
def gated_arc_length(positions: np.ndarray, stop_gate_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative arc length per frame, robust to jitter at stops.

    A frame is *kept* when it lies at least ``stop_gate_m`` from the last kept frame; the arc
    length grows by the chord between consecutive kept frames, and a frame that is not kept
    inherits the arc length of the last kept one. The last frame is always kept (its chord may
    be shorter than the gate) so the path ends where the trajectory ends.

    Returns ``(s [N], kept [K] frame indices)``; ``s`` is non-decreasing, ``s[kept]`` strictly
    increasing except possibly when all frames coincide.
    """
    P = np.asarray(positions, dtype=np.float64)  # [N, 3]
    n = len(P)
    s = np.zeros(n)
    if stop_gate_m <= 0:
        steps = np.linalg.norm(np.diff(P, axis=0), axis=1)  # Σ ||p_f - p_{f+1}|| (Eq. 3)
        s[1:] = np.cumsum(steps)
        return s, np.flatnonzero(np.r_[True, steps > 0])
    kept: list[int] = [0]
    last = P[0]
    acc = 0.0
    for f in range(1, n):
        d = float(np.linalg.norm(P[f] - last))
        if d >= stop_gate_m or (f == n - 1 and d > 0):
            acc += d
            last = P[f]
            kept.append(f)
        s[f] = acc
    return s, np.asarray(kept, dtype=np.int64)


def resample_by_arc_length(positions: np.ndarray, s: np.ndarray, kept: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions at arc lengths ``0, step, 2·step, …`` (linear between kept frames).

    Returns ``(s_res [M], P_res [M, 3])``.
    """
    s_k = s[kept]
    P_k = np.asarray(positions, dtype=np.float64)[kept]
    total = float(s_k[-1]) if len(s_k) else 0.0
    n_samples = int(np.floor(total / step_m)) + 1
    s_res = np.arange(n_samples) * step_m
    if len(s_k) < 2:
        return s_res[:1], P_k[:1]
    P_res = np.stack([np.interp(s_res, s_k, P_k[:, c]) for c in range(3)], axis=1)
    return s_res, P_res


# ---------------------------------------------------------------------------------------------
# 3-4. Heading change and node detection
# ---------------------------------------------------------------------------------------------
def vector_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors, rad in [0, π]: ``arccos(a·b / |a||b|)`` (Eq. 1) via atan2."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)


def heading_change(P_res: np.ndarray, half_window: int) -> np.ndarray:
    """Angle between the chord ``P[j-h] → P[j]`` and the chord ``P[j] → P[j+h]``.

    ``[M, 3] -> [M]``; NaN where the window does not fit (the first and last ``h`` samples).
    """
    M = len(P_res)
    out = np.full(M, np.nan)
    h = int(half_window)
    if M < 2 * h + 1 or h < 1:
        return out
    before = P_res[h : M - h] - P_res[: M - 2 * h]  # [M-2h, 3]
    after = P_res[2 * h :] - P_res[h : M - h]
    out[h : M - h] = vector_angle(before, after)
    return out


def _nms(alpha: np.ndarray, s_res: np.ndarray, threshold: float, radius: float) -> np.ndarray:
    """Greedy non-maximum suppression along the arc; returns kept sample indices, sorted."""
    cand = np.flatnonzero(np.nan_to_num(alpha, nan=-1.0) >= threshold)
    if len(cand) == 0:
        return cand
    # Strongest first; ties broken by position along the path (deterministic).
    order = cand[np.lexsort((cand, -alpha[cand]))]
    kept: list[int] = []
    for j in order:
        if all(abs(s_res[j] - s_res[k]) >= radius for k in kept):
            kept.append(int(j))
    return np.sort(np.asarray(kept, dtype=np.int64))


def detect_nodes(positions: np.ndarray, params: TrajectoryParams = TrajectoryParams()) -> np.ndarray:
    """Frame indices of the trajectory nodes, first and last frame included. ``[N, 3] -> [m+1]``."""
    P = np.asarray(positions, dtype=np.float64)
    n = len(P)
    if n < 2:
        raise ValueError(f"a trajectory needs at least 2 poses to have nodes and edges, got {n}")
    s, kept = gated_arc_length(P, params.stop_gate_m)
    s_res, P_res = resample_by_arc_length(P, s, kept, params.resample_step_m)
    h = max(1, int(round(0.5 * params.window_m / params.resample_step_m)))
    alpha = heading_change(P_res, h)
    peaks = _nms(alpha, s_res, np.deg2rad(params.turn_threshold_deg), params.nms_radius_m)
    # Map each peak back to the frame nearest in arc length (first such frame on ties, e.g. at a stop).
    frames = []
    for j in peaks:
        target = s_res[j]
        i = int(np.searchsorted(s, target, side="left"))
        if i > 0 and (i >= n or abs(s[i - 1] - target) <= abs(s[i] - target)):
            i = i - 1
            # walk back to the first frame with this arc length (stopped vehicle)
            while i > 0 and s[i - 1] == s[i]:
                i -= 1
        frames.append(min(max(i, 0), n - 1))
    nodes = np.unique(np.r_[0, np.asarray(frames, dtype=np.int64), n - 1])
    return nodes


# ---------------------------------------------------------------------------------------------
# 5. Node and edge features (Eq. 1-5) and the per-sequence importance term (Eq. 9)
# ---------------------------------------------------------------------------------------------
def node_angles(node_positions: np.ndarray) -> np.ndarray:
    """Turning angle at each inner node, rad (Eq. 1, without the paper's π/180 slip). ``[m+1, 3] -> [m-1]``."""
    Npos = np.asarray(node_positions, dtype=np.float64)
    if len(Npos) < 3:
        return np.zeros(0)
    d_in = Npos[1:-1] - Npos[:-2]  # d_{n_{k-1} n_k} = n_k - n_{k-1}
    d_out = Npos[2:] - Npos[1:-1]  # d_{n_k n_{k+1}} = n_{k+1} - n_k
    return vector_angle(d_in, d_out)  # Eq. 1


def _mean_std(x: np.ndarray) -> tuple[float, float]:
    """Population mean and std (1/m as in Eq. 2, 4, 5); (0, 0) for an empty set."""
    if len(x) == 0:
        return 0.0, 0.0
    return float(np.mean(x)), float(np.std(x))


def trajectory_features(positions: np.ndarray, params: TrajectoryParams = TrajectoryParams()) -> TrajectoryFeatures:
    """All trajectory quantities of one sequence from its positions ``[N, 3]`` (any world frame)."""
    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"positions must be [N, 3], got {P.shape}")
    if not np.all(np.isfinite(P)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(P), axis=1))[0])
        raise ValueError(f"positions must be finite; frame {bad} is {P[bad]}")
    nodes = detect_nodes(P, params)  # [m+1]
    s, _ = gated_arc_length(P, params.stop_gate_m)

    theta = node_angles(P[nodes])  # Eq. 1, [m-1]
    theta_mean, theta_std = _mean_std(theta)  # Eq. 2

    i, j = nodes[:-1], nodes[1:]
    edge_length = s[j] - s[i]  # Eq. 3: Σ_{f=i}^{j-1} ||p_f - p_{f+1}|| on the gated path
    edge_time = (j - i) / params.lidar_rate_hz  # elapsed time (paper: (j-i+1)/r, see module doc)
    edge_speed = edge_length / edge_time  # Eq. 3
    v_mean, v_std = _mean_std(edge_speed)  # Eq. 4
    l_mean, l_std = _mean_std(edge_length)  # Eq. 5

    # Eq. 9, first term: Σ_{k=1}^{m-1} |v_{k-1,k} - v_{k,k+1}| θ_k
    turn_speed_sum = float(np.sum(np.abs(edge_speed[:-1] - edge_speed[1:]) * theta)) if len(theta) else 0.0
    length_m = float(np.sum(edge_length))  # Eq. 9, second term's numerator (whole trajectory)

    return TrajectoryFeatures(
        n_frames=len(P),
        node_frames=nodes,
        theta=theta,
        edge_length=edge_length,
        edge_speed=edge_speed,
        theta_mean=theta_mean,
        theta_std=theta_std,
        l_mean=l_mean,
        l_std=l_std,
        v_mean=v_mean,
        v_std=v_std,
        turn_speed_sum=turn_speed_sum,
        length_m=length_m,
        params=params,
    )


# ---------------------------------------------------------------------------------------------
# Sample feature: outlier proportion (Eq. 6-7)
# ---------------------------------------------------------------------------------------------
def pair_outliers(Q_i: np.ndarray, Q_j: np.ndarray, T_i_j: np.ndarray, eps_m: float) -> tuple[int, int]:
    """Outliers of scan i against scan j under the true relative pose (Eq. 6).

    ``T_i_j`` maps points of frame j into frame i (``inv(T_world_i) @ T_world_j``). Q_i is moved
    into frame j with ``T_j_i = inv(T_i_j)``; a point is an outlier when its nearest neighbour in
    Q_j is farther than ``eps_m``. Returns ``(Num(Q_i^o), Num(Q_i))``.
    """
    Q_i = np.asarray(Q_i)[:, :3]
    Q_j = np.asarray(Q_j)[:, :3]
    if len(Q_i) == 0:
        return 0, 0
    if len(Q_j) == 0:
        return len(Q_i), len(Q_i)
    Q_i_in_j = transform_points(se3_inverse(T_i_j), Q_i)  # Q'_{i+1} = R Q_i + t
    tree = cKDTree(np.asarray(Q_j, dtype=np.float64))
    # distance_upper_bound: neighbours beyond eps come back as inf, which is all we need.
    dist, _ = tree.query(Q_i_in_j, k=1, distance_upper_bound=eps_m)
    n_out = int(np.count_nonzero(~(dist <= eps_m)))
    return n_out, int(len(Q_i))


def outlier_proportion(n_outliers: ArrayLike, n_points: ArrayLike) -> float:
    """s_o = Σ Num(Q_i^o) / Σ Num(Q_i) (Eq. 7); NaN when no scan pair was measured."""
    total = float(np.sum(n_points))
    if total == 0:
        return float("nan")
    return float(np.sum(n_outliers)) / total


def scan_pair_plan(scan_frames: np.ndarray, frame_stride: int, max_pairs: int = 0) -> list[tuple[int, int]]:
    """Pairs ``(f, f + stride)`` with both scans present, on the chain ``f0, f0+s, f0+2s, …``.

    ``f0`` is the first scan frame. ``max_pairs > 0`` keeps that many pairs evenly spread over
    the sequence. Works on frame numbers only (no scan is read).
    """
    frames = np.asarray(scan_frames, dtype=np.int64)
    if len(frames) < 2 or frame_stride < 1:
        return []
    present = set(frames.tolist())
    f0 = int(frames[0])
    starts = [f for f in range(f0, int(frames[-1]) - frame_stride + 1, frame_stride)
              if f in present and f + frame_stride in present]
    if max_pairs and len(starts) > max_pairs:
        pick = np.unique(np.round(np.linspace(0, len(starts) - 1, max_pairs)).astype(int))
        starts = [starts[k] for k in pick]
    return [(f, f + frame_stride) for f in starts]


# ---------------------------------------------------------------------------------------------
# Pool-level diversity: normalisation and Eq. 8-9
# ---------------------------------------------------------------------------------------------
# The five terms of Eq. 8-9, in λ order. Units: rad, m, m/s, rad·m/s, 1.
SCORE_TERMS = ("theta_std", "l_std", "v_std", "turn_speed_sum", "length_share")
NORMALISATIONS = ("robust", "minmax", "none")


def normalisation_stats(values: np.ndarray, kind: str) -> tuple[float, float]:
    """``(shift, scale)`` for one term over the pool; the normalised term is ``(x - shift) / scale``.

    - ``robust`` (default): shift = pool minimum, scale = inter-quartile range (falls back to the
      range, then 1, when the spread is zero). Every term ends up ≥ 0 with a typical spread of 1,
      so the λ weigh comparable quantities whatever the units, and one extreme sequence (a
      highway at 25 m/s, a 5 km loop) does not squash the others as it would under min-max.
      The shift changes no cardinality selection (Σx = u adds u·shift to every candidate set)
      and keeps scores non-negative for the budgeted (knapsack) variant.
    - ``minmax``: shift = min, scale = max - min (1 when zero): terms in [0, 1].
    - ``none``: the paper's raw sums (shift 0, scale 1); units mix.
    """
    x = np.asarray(values, dtype=np.float64)
    if kind == "none" or len(x) == 0:
        return 0.0, 1.0
    lo, hi = float(np.min(x)), float(np.max(x))
    if kind == "minmax":
        return lo, (hi - lo) if hi > lo else 1.0
    if kind == "robust":
        q25, q75 = np.percentile(x, [25, 75])
        scale = float(q75 - q25)
        if not scale > 0:
            scale = hi - lo if hi > lo else 1.0
        return lo, scale
    raise ValueError(f"unknown normalisation {kind!r}; expected one of {NORMALISATIONS}")


def pool_term_stats(terms: dict[str, np.ndarray], kind: str) -> dict[str, tuple[float, float]]:
    """``normalisation_stats`` for every score term of the pool (terms as produced by ``raw_terms``)."""
    return {name: normalisation_stats(terms[name], kind) for name in SCORE_TERMS}


def raw_terms(theta_std, l_std, v_std, turn_speed_sum, length_m, total_length_m: float | None = None) -> dict[str, np.ndarray]:
    """The five Eq. 8-9 terms before weighting; ``length_share`` = L_s / Σ_pool L (Eq. 9)."""
    length_m = np.asarray(length_m, dtype=np.float64)
    total = float(np.sum(length_m)) if total_length_m is None else float(total_length_m)
    share = length_m / total if total > 0 else np.zeros_like(length_m)
    return {
        "theta_std": np.asarray(theta_std, dtype=np.float64),
        "l_std": np.asarray(l_std, dtype=np.float64),
        "v_std": np.asarray(v_std, dtype=np.float64),
        "turn_speed_sum": np.asarray(turn_speed_sum, dtype=np.float64),
        "length_share": share,
    }


def diversity_scores(
    terms: dict[str, np.ndarray],
    lambdas: tuple[float, float, float, float, float],
    stats: dict[str, tuple[float, float]],
) -> tuple[np.ndarray, np.ndarray]:
    """``(F_Var [N], F_Impor [N])`` from raw terms, λ1..λ5 and pool normalisation stats."""
    if len(lambdas) != 5:
        raise ValueError(f"expected 5 weights λ1..λ5, got {len(lambdas)}")
    z = {k: (terms[k] - stats[k][0]) / stats[k][1] for k in SCORE_TERMS}
    l1, l2, l3, l4, l5 = (float(x) for x in lambdas)
    F_var = l1 * z["theta_std"] + l2 * z["l_std"] + l3 * z["v_std"]  # Eq. 8
    F_impor = l4 * z["turn_speed_sum"] + l5 * z["length_share"]  # Eq. 9
    return F_var, F_impor


def params_hash(params: dict) -> str:
    """Stable short hash of a parameter dict (keys sorted), for caches."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]
