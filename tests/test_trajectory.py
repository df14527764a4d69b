"""ITSS trajectory features (core/trajectory.py) and the per-sequence disk path (data/features_io.py)."""

from __future__ import annotations

import numpy as np
import pytest

from activelo_dist.core.se3 import euler_to_rotation, make_se3, se3_inverse, transform_points
from activelo_dist.core.trajectory import (
    SCORE_TERMS,
    TrajectoryParams,
    detect_nodes,
    diversity_scores,
    gated_arc_length,
    node_angles,
    normalisation_stats,
    outlier_proportion,
    pair_outliers,
    pool_term_stats,
    raw_terms,
    scan_pair_plan,
    trajectory_features,
)


def polyline(corners, step=1.0):
    """Points every ``step`` metres along the polyline through ``corners`` (each corner a sample)."""
    corners = [np.asarray(c, dtype=np.float64) for c in corners]
    out = []
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        n = int(round(np.linalg.norm(b - a) / step))
        out.extend(a + (b - a) * t / n for t in range(n))
    out.append(corners[-1])
    return np.asarray(out)


def random_rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return make_se3(euler_to_rotation(rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-1e4, 1e4, 3))


L_SHAPE = [(0, 0, 0), (100, 0, 0), (100, 80, 0)]
RECT_FROM_MID_SIDE = [(50, 0, 0), (100, 0, 0), (100, 60, 0), (0, 60, 0), (0, 0, 0), (50, 0, 0)]


# ---------------------------------------------------------------------------------------------
# shapes
# ---------------------------------------------------------------------------------------------
def test_straight_line_has_no_inner_nodes():
    P = polyline([(0, 0, 0), (500, 0, 0)])
    f = trajectory_features(P)
    assert f.node_frames.tolist() == [0, len(P) - 1]
    assert f.n_inner_nodes == 0 and f.theta_mean == 0 and f.theta_std == 0
    assert f.l_mean == pytest.approx(500.0)
    assert f.v_mean == pytest.approx(10.0)  # 1 m per frame at 10 Hz


def test_straight_line_with_noise_and_a_long_stop_has_no_inner_nodes():
    rng = np.random.default_rng(3)
    P = polyline([(0, 0, 0), (300, 0, 0)])
    stop = np.repeat(P[150:151], 300, axis=0)  # 30 s standing still
    P = np.vstack([P[:150], stop, P[150:]])
    P = P + rng.normal(0, 0.02, P.shape)  # RTK-like jitter, also while stopped
    f = trajectory_features(P)
    assert f.n_inner_nodes == 0
    # jitter at the stop must not add length: 300 frames x ~3 cm would add ~9 m
    assert f.length_m == pytest.approx(300.0, rel=0.01)
    # the stop counts as time on the edge: 300 m over 750 frames (-1) at 10 Hz
    assert f.v_mean == pytest.approx(300.0 / ((len(P) - 1) / 10.0), rel=0.01)


def test_l_shape_has_one_inner_node_of_90_degrees_in_radians():
    P = polyline(L_SHAPE)
    f = trajectory_features(P)
    assert f.node_frames.tolist() == [0, 100, 180]
    assert f.theta == pytest.approx([np.pi / 2])  # radians, not the paper's arccos·π/180
    assert f.edge_length == pytest.approx([100.0, 80.0])


def test_rectangle_from_the_middle_of_a_side_has_four_inner_nodes():
    P = polyline(RECT_FROM_MID_SIDE)
    f = trajectory_features(P)
    assert f.n_inner_nodes == 4
    corners = np.array(RECT_FROM_MID_SIDE[1:5], dtype=float)
    assert np.allclose(P[f.node_frames[1:-1]], corners, atol=1.0)
    assert f.theta == pytest.approx([np.pi / 2] * 4)
    assert f.edge_length == pytest.approx([50, 60, 100, 60, 50])


@pytest.mark.parametrize("sigma", [0.03, 0.1])
def test_nodes_are_robust_to_gps_noise(sigma):
    rng = np.random.default_rng(7)
    P = polyline(RECT_FROM_MID_SIDE)
    f = trajectory_features(P + rng.normal(0, sigma, P.shape))
    assert f.n_inner_nodes == 4
    assert np.allclose(f.theta, np.pi / 2, atol=np.deg2rad(3))
    assert np.allclose(f.node_frames, [0, 50, 110, 210, 270, 320], atol=2)


def test_rounded_turn_is_one_node_and_a_lane_change_is_none():
    # 90° turn of radius 10 m between two 100 m straights
    arc = [(100 + 10 * np.sin(a), 10 - 10 * np.cos(a), 0) for a in np.linspace(0, np.pi / 2, 16)]
    P = polyline([(0, 0, 0)] + arc + [(110, 110, 0)], step=1.0)
    f = trajectory_features(P)
    assert f.n_inner_nodes == 1
    assert f.theta[0] == pytest.approx(np.pi / 2, abs=np.deg2rad(10))
    # lane change: 3.5 m lateral over 40 m on a 300 m straight
    x = np.arange(0, 300.0, 1.0)
    y = 3.5 / (1 + np.exp(-(x - 150) / 6))
    f2 = trajectory_features(np.c_[x, y, np.zeros_like(x)])
    assert f2.n_inner_nodes == 0


def test_nms_merges_nearby_candidates_and_respects_the_radius():
    # two 90° turns 8 m apart (a jog) are closer than nms_radius: one node (the turn shows as ~0° net)
    P = polyline([(0, 0, 0), (100, 0, 0), (100, 8, 0), (200, 8, 0)])
    nodes = detect_nodes(P)
    assert len(nodes) - 2 <= 1
    # with a small radius and window both corners are found
    p = TrajectoryParams(window_m=4.0, nms_radius_m=4.0)
    assert len(detect_nodes(P, p)) - 2 == 2


# ---------------------------------------------------------------------------------------------
# hand-computed values
# ---------------------------------------------------------------------------------------------
def test_hand_computed_polyline_values():
    # seg 1: 40 m at 1 m/frame (10 m/s); seg 2: 30 m at 0.5 m/frame (5 m/s) after a 90° left turn;
    # seg 3: 50·√2 m at 1 m/frame along the diagonal, a 45° right turn.
    seg1 = polyline([(0, 0, 0), (40, 0, 0)], 1.0)
    seg2 = polyline([(40, 0, 0), (40, 30, 0)], 0.5)
    seg3 = polyline([(40, 30, 0), (90, 80, 0)], np.sqrt(2))  # 50 frames of √2 m
    P = np.vstack([seg1[:-1], seg2[:-1], seg3])
    f = trajectory_features(P)
    assert f.node_frames.tolist() == [0, 40, 100, 150]
    assert f.theta == pytest.approx([np.pi / 2, np.pi / 4])  # Eq. 1
    assert f.theta_mean == pytest.approx(3 * np.pi / 8)  # Eq. 2
    assert f.theta_std == pytest.approx(np.pi / 8)
    L3 = 50 * np.sqrt(2)
    assert f.edge_length == pytest.approx([40, 30, L3])  # Eq. 3
    assert f.edge_speed == pytest.approx([10, 5, L3 / 5.0])  # l / ((j - i) / r)
    assert f.l_mean == pytest.approx(np.mean([40, 30, L3]))  # Eq. 5
    assert f.l_std == pytest.approx(np.std([40, 30, L3]))
    assert f.v_mean == pytest.approx(np.mean([10, 5, L3 / 5]))  # Eq. 4
    assert f.v_std == pytest.approx(np.std([10, 5, L3 / 5]))
    # Eq. 9 first term: |10-5|·π/2 + |5-L3/5|·π/4
    assert f.turn_speed_sum == pytest.approx(5 * np.pi / 2 + abs(5 - L3 / 5) * np.pi / 4)
    assert f.length_m == pytest.approx(70 + L3)


def test_node_angles_is_eq1_in_radians():
    nodes = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 0]], dtype=float)
    th = node_angles(nodes)
    assert th == pytest.approx([np.pi / 2, 3 * np.pi / 4])
    assert np.all((th >= 0) & (th <= np.pi))


def test_gated_arc_length_equals_eq3_when_every_step_exceeds_the_gate():
    rng = np.random.default_rng(0)
    P = np.cumsum(rng.uniform(0.3, 1.0, (200, 3)) * rng.choice([-1, 1], (200, 3)), axis=0)
    s, _ = gated_arc_length(P, 0.2)
    steps = np.linalg.norm(np.diff(P, axis=0), axis=1)
    assert s[-1] == pytest.approx(steps.sum())


# ---------------------------------------------------------------------------------------------
# invariance
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_trajectory_feature_is_invariant_to_a_rigid_transform(seed):
    rng = np.random.default_rng(seed)
    P = polyline(RECT_FROM_MID_SIDE + [(50, -40, 3), (120, -40, 5)]) + rng.normal(0, 0.05, (1, 3))
    P = P + rng.normal(0, 0.03, P.shape)
    G = random_rigid(seed)
    P2 = transform_points(G, P)
    a, b = trajectory_features(P).as_row(), trajectory_features(P2).as_row()
    assert a["node_frames"] == b["node_frames"]
    for k in a:
        if k == "node_frames":
            continue
        assert np.allclose(a[k], b[k], rtol=1e-6, atol=1e-6), k


def test_outliers_are_invariant_to_a_rigid_transform_of_the_world():
    rng = np.random.default_rng(5)
    world = _scene(rng)
    T_w = [make_se3(euler_to_rotation(np.array([0, 0, 0.1 * k])), np.array([1.0 * k, 0.2 * k, 0])) for k in range(2)]
    scans = [transform_points(se3_inverse(T), world) + rng.normal(0, 0.01, world.shape) for T in T_w]
    scans[1] = np.vstack([scans[1], rng.uniform(-30, 30, (300, 3))])
    G = random_rigid(9)
    T_rel = se3_inverse(T_w[0]) @ T_w[1]
    T_rel2 = se3_inverse(G @ T_w[0]) @ (G @ T_w[1])
    assert pair_outliers(scans[0], scans[1], T_rel, 0.3) == pair_outliers(scans[0], scans[1], T_rel2, 0.3)


# ---------------------------------------------------------------------------------------------
# outlier proportion (Eq. 6-7)
# ---------------------------------------------------------------------------------------------
def _scene(rng, n=6000):
    """Dense points on a floor and three walls (spacing well below ε = 0.3 m)."""
    k = n // 4
    return np.vstack([
        np.c_[rng.uniform(-15, 15, k), rng.uniform(-15, 15, k), np.full(k, -1.7)],
        np.c_[np.full(k, 12.0), rng.uniform(-15, 15, k), rng.uniform(-1.7, 3, k)],
        np.c_[rng.uniform(-15, 15, k), np.full(k, 10.0), rng.uniform(-1.7, 3, k)],
        np.c_[rng.uniform(-15, 15, k), np.full(k, -9.0), rng.uniform(-1.7, 3, k)],
    ])


def _two_scans(rng, dense=60000):
    T_w0 = np.eye(4)
    T_w1 = make_se3(euler_to_rotation(np.array([0.0, 0.01, 0.08])), np.array([0.9, 0.15, 0.02]))
    # each scan samples the same surfaces independently (like a real LiDAR), densely
    Q0 = transform_points(se3_inverse(T_w0), _scene(rng, dense))
    Q1 = transform_points(se3_inverse(T_w1), _scene(rng, dense))
    return Q0, Q1, se3_inverse(T_w0) @ T_w1


def test_static_scene_under_the_true_pose_has_almost_no_outliers():
    rng = np.random.default_rng(0)
    Q0, Q1, T_0_1 = _two_scans(rng)
    n_out, n = pair_outliers(Q0, Q1, T_0_1, 0.3)
    assert n == len(Q0)
    assert n_out / n < 0.03
    # the same cloud seen from two poses: exactly zero
    Q1_same = transform_points(se3_inverse(T_0_1), Q0)
    assert pair_outliers(Q0, Q1_same, T_0_1, 0.3)[0] == 0


def test_outliers_rise_when_points_are_added_or_moved():
    rng = np.random.default_rng(1)
    Q0, Q1, T_0_1 = _two_scans(rng)
    base = pair_outliers(Q0, Q1, T_0_1, 0.3)
    # points added to scan 0 that scan 1 does not see (a car that left): they are outliers
    extra = rng.uniform([-10, -8, -1], [10, 8, 1], (6000, 3))
    added = pair_outliers(np.vstack([Q0, extra]), Q1, T_0_1, 0.3)
    assert added[0] - base[0] >= 0.95 * 6000
    assert added[0] / added[1] > base[0] / base[1] + 0.05
    # a block of points moved by 2 m (a moving object)
    Q0m = Q0.copy()
    sel = np.flatnonzero(np.abs(Q0m[:, 0] - 12.0) < 1e-6)  # the x wall (scan 0 is the world frame)
    Q0m[sel, 0] -= 2.0
    moved = pair_outliers(Q0m, Q1, T_0_1, 0.3)
    assert moved[0] - base[0] >= 0.9 * len(sel)
    # the wrong pose makes things worse too
    wrong = pair_outliers(Q0, Q1, make_se3(np.eye(3), np.zeros(3)), 0.3)
    assert wrong[0] > 3 * max(base[0], 1)


def test_outlier_proportion_is_the_pooled_ratio():
    assert outlier_proportion(np.array([1, 3]), np.array([10, 30])) == pytest.approx(0.1)
    assert outlier_proportion(np.array([10, 0]), np.array([10, 90])) == pytest.approx(0.1)  # not the mean of o_i
    assert np.isnan(outlier_proportion(np.array([]), np.array([])))


def test_scan_pair_plan_uses_only_present_pairs_on_the_stride_chain():
    assert scan_pair_plan(np.array([0, 1, 2, 3, 4]), 1) == [(0, 1), (1, 2), (2, 3), (3, 4)]
    assert scan_pair_plan(np.array([0, 1, 2, 4, 5]), 1) == [(0, 1), (1, 2), (4, 5)]
    assert scan_pair_plan(np.array([0, 1, 2, 3, 4]), 2) == [(0, 2), (2, 4)]
    assert scan_pair_plan(np.array([0, 2, 3, 6]), 2) == [(0, 2)]  # 4 missing: (2,4) and (4,6) drop
    assert scan_pair_plan(np.array([7]), 1) == []
    plan = scan_pair_plan(np.arange(101), 1, max_pairs=5)
    assert len(plan) == 5 and plan[0] == (0, 1) and plan[-1] == (99, 100)


# ---------------------------------------------------------------------------------------------
# pool-level scores (Eq. 8-9)
# ---------------------------------------------------------------------------------------------
def test_normalisation_stats():
    x = np.array([0.0, 1, 2, 3, 100])
    assert normalisation_stats(x, "none") == (0.0, 1.0)
    assert normalisation_stats(x, "minmax") == (0.0, 100.0)
    shift, scale = normalisation_stats(x, "robust")
    assert shift == 0.0 and scale == pytest.approx(2.0)  # IQR, not dominated by the 100
    assert normalisation_stats(np.zeros(4), "robust") == (0.0, 1.0)
    assert normalisation_stats(np.array([0, 0, 0, 0, 5.0]), "robust") == (0.0, 5.0)  # zero IQR: range
    with pytest.raises(ValueError):
        normalisation_stats(x, "zscore")


def test_diversity_scores_follow_eq8_eq9():
    terms = raw_terms([0.1, 0.3], [10.0, 50.0], [1.0, 2.0], [5.0, 0.0], [100.0, 300.0])
    assert terms["length_share"] == pytest.approx([0.25, 0.75])  # L_s / Σ L (Eq. 9)
    stats = pool_term_stats(terms, "none")
    F_var, F_impor = diversity_scores(terms, (1, 2, 3, 4, 5), stats)
    assert F_var == pytest.approx([0.1 + 20 + 3, 0.3 + 100 + 6])
    assert F_impor == pytest.approx([20 + 1.25, 0 + 3.75])
    stats = pool_term_stats(terms, "robust")
    F_var, F_impor = diversity_scores(terms, (1, 0, 0, 0, 0), stats)
    assert np.all(F_var >= 0) and F_impor == pytest.approx([0, 0])
    assert set(stats) == set(SCORE_TERMS)


# ---------------------------------------------------------------------------------------------
# disk path: sequence_features (no Ray), time offset invariance
# ---------------------------------------------------------------------------------------------
def _write_rect_sequence(root, sid, times_offset=0.0, G=None):
    from activelo_dist.data.kitti import write_scan, write_sequence_meta

    P = polyline(RECT_FROM_MID_SIDE, 2.0)
    n = len(P)
    yaw = np.zeros(n)
    d = np.diff(P, axis=0)
    yaw[:-1] = np.arctan2(d[:, 1], d[:, 0])
    yaw[-1] = yaw[-2]
    T = np.stack([make_se3(euler_to_rotation(np.array([0, 0, y])), p) for y, p in zip(yaw, P, strict=True)])
    if G is not None:
        T = G @ T
    write_sequence_meta(root, sid, T, times=np.arange(n) / 10.0 + times_offset)
    rng = np.random.default_rng(0)
    world = transform_points(G if G is not None else np.eye(4), _scene(rng, 8000) + np.array([50.0, 0, 0]))
    for f in range(3):
        write_scan(root, sid, f, np.c_[transform_points(se3_inverse(T[f]), world), np.ones(len(world))].astype(np.float32))
    return n


def test_sequence_features_on_disk_are_invariant_to_time_offset_and_rigid_transform(tmp_path):
    from activelo_dist.data.features_io import FeatureParams, sequence_features

    n = _write_rect_sequence(tmp_path, "a")
    _write_rect_sequence(tmp_path, "b", times_offset=1234.5)
    _write_rect_sequence(tmp_path, "c", G=random_rigid(4))
    p = FeatureParams(outlier_eps_m=0.3)
    a, b, c = (sequence_features(tmp_path, s, p) for s in "abc")
    assert a["n_frames"] == n and a["n_inner_nodes"] == 4 and a["n_scan_pairs"] == 2
    assert 0 <= a["s_o"] < 0.05
    for other in (b, c):
        assert other["node_frames"] == a["node_frames"]
        for k in ("theta_mean", "theta_std", "l_mean", "l_std", "v_mean", "v_std", "turn_speed_sum", "length_m", "s_o"):
            assert other[k] == pytest.approx(a[k], rel=1e-5, abs=1e-4), k  # pose files keep ~10 digits
    assert a["params_hash"] == p.hash() and a["param_outlier_eps_m"] == 0.3


def test_sequence_features_on_real_kitti(kitti_root):
    from activelo_dist.data.features_io import sequence_features

    r = sequence_features(kitti_root, "07")
    assert r["n_frames"] == 1101 and r["n_scan_pairs"] == 4
    assert r["n_inner_nodes"] >= 3  # 07 is an urban loop with several intersections
    assert 500 < r["length_m"] < 800  # ~695 m
    assert 0 <= r["s_o"] < 0.2
    assert 3 < r["v_mean"] < 12
