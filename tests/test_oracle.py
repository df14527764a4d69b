"""The oracle's ranking quantity: the true translation and rotation error of each predicted pair.

(That AIS scores, unlike the oracle, do not read the pool's pose files is tested with the
poseless pools, tests/test_poseless.py.)
"""

import numpy as np


def test_oracle_error_is_the_true_translation_error():
    from activelo_dist.core.se3 import euler_to_rotation, make_se3
    from activelo_dist.model.oracle import pair_errors

    T_gt = np.stack([make_se3(euler_to_rotation(np.array([0.0, 0.0, 0.1])), np.array([1.0, 0.0, 0.0]))] * 2)
    T_pred = T_gt.copy()
    T_pred[1] = T_gt[1] @ make_se3(euler_to_rotation(np.array([0.0, 0.0, np.radians(2.0)])), np.array([0.0, 0.3, 0.0]))
    t, r = pair_errors(T_pred, T_gt)
    np.testing.assert_allclose(t, [0.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(r, [0.0, 2.0], atol=1e-9)


def _plane_scan(rng, T_world_sensor):
    """Points on a floor and four walls (a 20 x 16 m yard), seen from ``T_world_sensor``, in its frame."""
    n = 6000
    floor = np.c_[rng.uniform(-10, 10, n), rng.uniform(-8, 8, n), np.full(n, -1.7)]
    walls = []
    for axis, at in ((0, -10.0), (0, 10.0), (1, -8.0), (1, 8.0)):
        w = np.c_[rng.uniform(-10, 10, n // 2), rng.uniform(-8, 8, n // 2), rng.uniform(-1.7, 2.0, n // 2)]
        w[:, axis] = at
        walls.append(w)
    pts = np.vstack([floor, *walls])
    Rt = T_world_sensor[:3, :3]
    return (pts - T_world_sensor[:3, 3]) @ Rt


def test_the_reducible_error_is_the_distance_to_the_loss_minimum_not_to_the_truth():
    """On a yard of exact planes, sampled independently in the two scans, the loss's minimiser lies at
    the true pose (to a few mm), so a prediction off by 0.2 m has a reducible error of 0.2 m; a
    prediction at the minimiser has none, whatever its true error."""
    from activelo_dist.config import LossParams
    from activelo_dist.core.se3 import euler_to_rotation, make_se3
    from activelo_dist.data.preprocess import preprocess_scan
    from activelo_dist.model.loss_minimum import loss_minimiser
    from activelo_dist.model.oracle import pair_errors, reducible_errors
    from activelo_dist.model.pairs import with_tree

    rng = np.random.default_rng(0)
    T_w_i = np.eye(4)
    T_w_j = make_se3(euler_to_rotation(np.array([0.0, 0.0, 0.05])), np.array([0.8, 0.1, 0.0]))
    prep = dict(voxel_size_m=0.3, normal_radius_m=1.0, n_points=256, dense_max_points=8192)
    src = preprocess_scan(_plane_scan(rng, T_w_j), **prep)
    tgt = with_tree(preprocess_scan(_plane_scan(rng, T_w_i), **prep))
    T_gt = np.linalg.inv(T_w_i) @ T_w_j  # T_i_j: frame j (source) into frame i (target)
    loss = LossParams()
    T_min = loss_minimiser(T_gt, src, tgt, loss)
    assert pair_errors(T_min[None], T_gt[None])[0][0] < 0.01
    off = T_gt @ make_se3(np.eye(3), np.array([0.0, 0.2, 0.0]))
    red = reducible_errors(np.stack([off, T_min, T_gt]), np.stack([T_gt] * 3), [(src, tgt)] * 3, loss)
    assert abs(red[0] - 0.2) < 0.01
    assert red[1] < 1e-9  # at the minimiser: nothing left to learn
    true_t = pair_errors(np.stack([off, T_min]), np.stack([T_gt] * 2))[0]
    assert true_t[0] > 0.19  # while the true error sees the offset too
