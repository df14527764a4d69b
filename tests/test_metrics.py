"""KITTI-protocol metrics on trajectories whose errors are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from activelo_dist.core.metrics import (
    KITTI_LENGTHS_M,
    average_rows,
    drift,
    last_frames_from_segment_length,
    pair_errors,
    segment_errors,
    sequence_errors,
    summarize,
    trajectory_distances,
)
from activelo_dist.core.se3 import (
    euler_to_rotation,
    integrate_relative,
    make_se3,
    relative_poses,
    rotation_angle,
    se3_inverse,
    so3_exp,
)


def straight(n: int, step: float) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = np.arange(n) * step
    return T


def yaw(a: float) -> np.ndarray:
    return euler_to_rotation(np.array([0.0, 0.0, a]))


def curvy(n: int, seed: int = 0) -> np.ndarray:
    """A smooth random 3-D drive: ~1 m per frame, slowly varying yaw and small pitch/roll."""
    rng = np.random.default_rng(seed)
    rel = []
    for i in range(n - 1):
        w = np.array([0.002 * np.sin(i / 17), 0.002 * np.cos(i / 23), 0.03 * np.sin(i / 40) + 0.002 * rng.normal()])
        t = np.array([1.0 + 0.2 * np.sin(i / 30), 0.02 * rng.normal(), 0.01 * rng.normal()])
        rel.append(make_se3(so3_exp(w), t))
    return integrate_relative(np.array(rel))


def devkit_reference(T_gt, T_est, lengths, step):
    """Line-by-line transliteration of evaluate_odometry.cpp (calcSequenceErrors) as a reference."""
    dist = [0.0]
    for i in range(1, len(T_gt)):
        dist.append(dist[-1] + float(np.linalg.norm(T_gt[i, :3, 3] - T_gt[i - 1, :3, 3])))
    errs = []
    for first in range(0, len(T_gt), step):
        for length in lengths:
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + length:
                    last = i
                    break
            if last == -1:
                continue
            d_gt = np.linalg.inv(T_gt[first]) @ T_gt[last]
            d_est = np.linalg.inv(T_est[first]) @ T_est[last]
            E = np.linalg.inv(d_est) @ d_gt
            c = 0.5 * (E[0, 0] + E[1, 1] + E[2, 2] - 1.0)
            errs.append((np.linalg.norm(E[:3, 3]) / length, np.arccos(max(min(c, 1.0), -1.0)) / length))
    return np.array(errs)


def test_trajectory_distances_and_strict_last_frame():
    T = straight(301, 1.0)
    dist = trajectory_distances(T)
    assert dist[0] == 0.0 and dist[-1] == pytest.approx(300.0)
    # The devkit takes the first frame whose distance is strictly greater than first + len.
    last = last_frames_from_segment_length(dist, np.array([0, 10, 200, 250]), 100.0)
    assert last.tolist() == [101, 111, -1, -1]  # 200+100 = 300 is reached, but never exceeded


def test_perfect_estimate_has_zero_error_in_any_world():
    T_gt = curvy(900)
    # Same trajectory expressed in another world frame: only relative poses are compared.
    T_w = make_se3(yaw(1.1) @ euler_to_rotation(np.array([0.1, -0.2, 0.0])), np.array([5.0, -3.0, 2.0]))
    errs = segment_errors(T_gt, T_w @ T_gt)
    assert len(errs) > 0
    t_rel, r_rel = drift(errs)
    assert t_rel < 1e-9 and r_rel < 1e-6
    pt, pr = pair_errors(T_gt, T_w @ T_gt)
    assert pt.max() < 1e-9 and pr.max() < 1e-5


def test_scaled_trajectory_has_two_percent_translation_drift():
    step = 0.1
    T_gt = straight(8001, step)  # 800 m
    T_est = T_gt.copy()
    T_est[:, :3, 3] *= 1.02
    errs = segment_errors(T_gt, T_est)
    t_rel, r_rel = drift(errs)
    # Each segment is len < d <= len + step long; its error is 0.02 d / len.
    assert 2.0 <= t_rel <= 2.0 * (1 + step / 100.0) + 1e-9
    assert r_rel == pytest.approx(0.0, abs=1e-9)
    # every length 100..700 contributes (800 needs more than 800 m): lengths seen
    assert set(errs.length_m.tolist()) == set(KITTI_LENGTHS_M[:-1])


def test_scaled_curvy_trajectory_keeps_scale_error():
    T_gt = curvy(1200, seed=3)
    T_est = T_gt.copy()
    T_est[:, :3, 3] *= 1.02
    errs = segment_errors(T_gt, T_est)
    # Scaling positions about the origin scales every relative translation by 1.02 while
    # keeping rotations, so ||t_err|| = 0.02 ||t_seg|| exactly, t_seg being the chord of the segment.
    d_gt = se3_inverse(T_gt[errs.first_frame]) @ T_gt[errs.last_frame]
    chord = np.linalg.norm(d_gt[:, :3, 3], axis=1)
    np.testing.assert_allclose(errs.t_err, 0.02 * chord / errs.length_m, rtol=1e-9)
    assert drift(errs)[1] == pytest.approx(0.0, abs=1e-6)


def test_identity_estimate_of_straight_line_is_hundred_percent():
    T_gt = straight(3001, 0.5)  # 1500 m
    T_est = np.tile(np.eye(4), (3001, 1, 1))
    t_rel, r_rel = drift(segment_errors(T_gt, T_est))
    assert 100.0 <= t_rel <= 100.0 * (1 + 0.5 / 100.0) + 1e-9
    assert r_rel == 0.0


def test_constant_yaw_rate_error_gives_known_rotation_drift():
    v, omega, n = 0.5, 1e-4, 4001  # 0.5 m per frame, 1e-4 rad extra yaw per frame, 2000 m
    T_gt = straight(n, v)
    rel_est = np.tile(make_se3(yaw(omega), np.array([v, 0.0, 0.0])), (n - 1, 1, 1))
    T_est = integrate_relative(rel_est)
    errs = segment_errors(T_gt, T_est)
    # A segment of nominal length L ends 2L+1 frames after its first frame (strictly > L metres),
    # so its rotation error is (2L+1)·omega; segments exist for first frames 0,10,… with first+2L+1 <= n-1.
    expected = []
    for first in range(0, n, 10):
        for L in KITTI_LENGTHS_M:
            k = int(2 * L + 1)
            if first + k <= n - 1:
                expected.append(k * omega / L)
    assert len(errs) == len(expected)
    r_expected = np.rad2deg(np.mean(expected)) * 100.0
    assert drift(errs)[1] == pytest.approx(r_expected, rel=1e-9)
    # ≈ 2·omega rad per metre → about 1.146 °/100 m
    assert drift(errs)[1] == pytest.approx(np.rad2deg(2 * omega) * 100, rel=0.01)


def test_matches_devkit_transliteration_on_noisy_drive():
    T_gt = curvy(700, seed=1)
    rng = np.random.default_rng(2)
    rel = relative_poses(T_gt)
    noise = make_se3(so3_exp(rng.normal(0, 2e-3, (len(rel), 3))), rng.normal(0, 0.02, (len(rel), 3)))
    T_est = integrate_relative(rel @ noise)
    ref = devkit_reference(T_gt, T_est, KITTI_LENGTHS_M, 10)
    errs = segment_errors(T_gt, T_est)
    assert len(errs) == len(ref) > 0
    np.testing.assert_allclose(errs.t_err, ref[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(errs.r_err, ref[:, 1], rtol=1e-7, atol=1e-10)


def test_pair_errors_recover_a_known_perturbation():
    T_gt = curvy(40, seed=4)
    delta = make_se3(yaw(np.deg2rad(0.5)), np.array([0.0, 0.1, 0.0]))
    T_est = integrate_relative(relative_poses(T_gt) @ delta)
    pt, pr = pair_errors(T_gt, T_est)
    assert pt.shape == (39,)
    np.testing.assert_allclose(pt, 0.1, atol=1e-9)
    np.testing.assert_allclose(pr, 0.5, atol=1e-6)


def test_short_sequence_has_no_drift_but_pair_errors():
    T_gt = straight(50, 0.8)  # 39 m
    delta = make_se3(yaw(np.deg2rad(0.2)), np.array([0.05, 0.0, 0.0]))
    T_est = integrate_relative(relative_poses(T_gt) @ delta)
    row = sequence_errors(T_gt, T_est).summary()
    assert row["t_rel"] is None and row["r_rel"] is None and row["n_segments"] == 0
    assert row["n_pairs"] == 49
    assert row["rpe_t"] == pytest.approx(0.05, abs=1e-9)
    assert row["rpe_r"] == pytest.approx(0.2, abs=1e-6)
    assert row["length_m"] == pytest.approx(49 * 0.8)


def test_group_pools_segments_not_sequence_means():
    long_gt = straight(6001, 0.1)  # 600 m, many segments
    short_gt = straight(1501, 0.1)  # 150 m, few segments
    a = long_gt.copy()
    a[:, :3, 3] *= 1.02
    b = short_gt.copy()
    b[:, :3, 3] *= 1.10
    sa, sb = sequence_errors(long_gt, a), sequence_errors(short_gt, b)
    ra, rb, pooled = sa.summary(), sb.summary(), summarize([sa, sb])
    n_a, n_b = ra["n_segments"], rb["n_segments"]
    assert n_a > 5 * n_b > 0
    assert pooled["n_segments"] == n_a + n_b
    assert pooled["t_rel"] == pytest.approx((ra["t_rel"] * n_a + rb["t_rel"] * n_b) / (n_a + n_b), rel=1e-12)
    assert pooled["t_rel"] < 0.5 * (ra["t_rel"] + rb["t_rel"])  # pooled weighting, not a mean of means
    assert pooled["n_pairs"] == ra["n_pairs"] + rb["n_pairs"]
    avg = average_rows([ra, rb, {"t_rel": None, "r_rel": None, "rpe_t": 1.0, "rpe_r": None}])
    assert avg["t_rel"] == pytest.approx(0.5 * (ra["t_rel"] + rb["t_rel"]))
    assert avg["rpe_t"] == pytest.approx((ra["rpe_t"] + rb["rpe_t"] + 1.0) / 3)


def test_drift_is_invariant_to_conjugation_of_rotation_error():
    """Rotation error angles do not depend on the body frame (KITTI camera vs LiDAR frame)."""
    T_gt = curvy(500, seed=5)
    rng = np.random.default_rng(6)
    rel = relative_poses(T_gt)
    T_est = integrate_relative(rel @ make_se3(so3_exp(rng.normal(0, 1e-3, (len(rel), 3))), np.zeros((len(rel), 3))))
    Tr = make_se3(euler_to_rotation(np.array([-np.pi / 2, 0.0, -np.pi / 2])), np.zeros(3))  # pure rotation
    e1 = segment_errors(T_gt, T_est)
    e2 = segment_errors(Tr @ T_gt @ se3_inverse(Tr), Tr @ T_est @ se3_inverse(Tr))
    np.testing.assert_allclose(e1.r_err, e2.r_err, atol=1e-10)
    np.testing.assert_allclose(e1.t_err, e2.t_err, atol=1e-10)  # pure rotation keeps norms too
    assert rotation_angle(Tr[:3, :3]) > 1.0


def test_shape_mismatch_is_rejected():
    with pytest.raises(ValueError, match="expected shape"):
        segment_errors(straight(10, 1.0), straight(9, 1.0))
