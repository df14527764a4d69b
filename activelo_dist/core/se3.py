"""SE(3) / SO(3) helpers on numpy arrays. Frames are named in variable names (``T_world_lidar``).

Conventions: a pose ``T_a_b`` maps points in frame b into frame a (``x_a = T_a_b @ x_b``).
The relative pose of frame j seen from frame i is ``T_i_j = inv(T_world_i) @ T_world_j``.
Euler angles are ``(roll, pitch, yaw)`` = rotations about x, y, z, composed ``Rz @ Ry @ Rx``.
"""

from __future__ import annotations

import numpy as np


def se3_inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of one or many rigid transforms. ``[..., 4, 4] -> [..., 4, 4]``."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def make_se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Build ``[..., 4, 4]`` from ``R [..., 3, 3]`` and ``t [..., 3]``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def relative_poses(T_world_lidar: np.ndarray) -> np.ndarray:
    """Consecutive relative poses ``T_i_{i+1}``. ``[N, 4, 4] -> [N-1, 4, 4]``."""
    T = np.asarray(T_world_lidar, dtype=np.float64)
    return se3_inverse(T[:-1]) @ T[1:]


def integrate_relative(T_rel: np.ndarray, T_world_first: np.ndarray | None = None) -> np.ndarray:
    """Chain relative poses back into a trajectory. ``[N-1, 4, 4] -> [N, 4, 4]``."""
    T_rel = np.asarray(T_rel, dtype=np.float64)
    out = np.empty((len(T_rel) + 1, 4, 4))
    out[0] = np.eye(4) if T_world_first is None else T_world_first
    for i, T in enumerate(T_rel):
        out[i + 1] = out[i] @ T
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T [4, 4]`` to ``points [N, 3]`` (extra columns are dropped)."""
    P = np.asarray(points)[:, :3]
    return P @ T[:3, :3].T + T[:3, 3]


def skew(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues: axis-angle ``[..., 3] -> R [..., 3, 3]``."""
    w = np.asarray(w, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    th = np.where(small, 1.0, theta)
    A = np.where(small, 1.0 - theta**2 / 6.0, np.sin(th) / th)
    B = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    return np.eye(3) + A * K + B * (K @ K)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of ``so3_exp`` for angles in [0, π). ``[..., 3, 3] -> [..., 3]``."""
    R = np.asarray(R, dtype=np.float64)
    theta = rotation_angle(R)[..., None]
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    small = theta < 1e-8
    s = np.where(small, 1.0, np.sin(np.where(small, 1.0, theta)))
    return np.where(small, 0.5 * v, v * theta / (2.0 * s))


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Geodesic angle of a rotation in radians, ``arccos((tr R - 1) / 2)``, clipped for round-off."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def euler_to_rotation(angles: np.ndarray) -> np.ndarray:
    """``(roll, pitch, yaw) [..., 3] -> R = Rz(yaw) Ry(pitch) Rx(roll) [..., 3, 3]``."""
    a = np.asarray(angles, dtype=np.float64)
    cr, sr = np.cos(a[..., 0]), np.sin(a[..., 0])
    cp, sp = np.cos(a[..., 1]), np.sin(a[..., 1])
    cy, sy = np.cos(a[..., 2]), np.sin(a[..., 2])
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def rotation_to_euler(R: np.ndarray) -> np.ndarray:
    """Inverse of ``euler_to_rotation`` (pitch in [-π/2, π/2]). ``[..., 3, 3] -> [..., 3]``."""
    R = np.asarray(R, dtype=np.float64)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def pose_to_vector(T: np.ndarray) -> np.ndarray:
    """``[..., 4, 4] -> (x, y, z, roll, pitch, yaw) [..., 6]``."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], rotation_to_euler(T[..., :3, :3])], axis=-1)


def _se3_V(w: np.ndarray) -> np.ndarray:
    """The left Jacobian ``V`` of SO(3) (``t = V rho`` in ``se3_exp``). ``[..., 3] -> [..., 3, 3]``."""
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = theta < 1e-8
    th = np.where(small, 1.0, theta)
    B = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(th)) / th**2)
    C = np.where(small, 1.0 / 6.0 - theta**2 / 120.0, (th - np.sin(th)) / th**3)
    return np.eye(3) + B * K + C * (K @ K)


def se3_log(T: np.ndarray) -> np.ndarray:
    """Twist ``(rho, w) [..., 6]`` of a rigid transform (rotation angle < π). Inverse of ``se3_exp``."""
    T = np.asarray(T, dtype=np.float64)
    w = so3_log(T[..., :3, :3])
    rho = np.linalg.solve(_se3_V(w), T[..., :3, 3][..., None])[..., 0]
    return np.concatenate([rho, w], axis=-1)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Rigid transform of a twist ``(rho, w) [..., 6] -> [..., 4, 4]``."""
    xi = np.asarray(xi, dtype=np.float64)
    rho, w = xi[..., :3], xi[..., 3:]
    return make_se3(so3_exp(w), np.einsum("...ij,...j->...i", _se3_V(w), rho))


def interpolate_poses(t: np.ndarray, T: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """Poses at ``t_query [M]`` on the SE(3) geodesic between the two poses of ``T [N, 4, 4]`` (at
    strictly increasing times ``t [N]``) that bracket each query: ``T_a exp(a log(T_a^-1 T_b))``.
    Queries outside ``[t[0], t[-1]]`` are a ValueError (no extrapolation). ``-> [M, 4, 4]``."""
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(t_query, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    if len(t) < 1 or np.any(np.diff(t) <= 0):
        raise ValueError("interpolate_poses: pose times must be strictly increasing")
    if len(q) and (q.min() < t[0] or q.max() > t[-1]):
        raise ValueError(f"interpolate_poses: query times [{q.min()}, {q.max()}] outside the poses' [{t[0]}, {t[-1]}]")
    if len(t) == 1:
        return np.repeat(T[:1], len(q), axis=0)
    b = np.clip(np.searchsorted(t, q, side="right"), 1, len(t) - 1)
    a = b - 1
    alpha = ((q - t[a]) / (t[b] - t[a]))[:, None]
    T_a_b = se3_inverse(T[a]) @ T[b]
    return T[a] @ se3_exp(alpha * se3_log(T_a_b))
