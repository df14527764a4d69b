"""AIS statistics (Eq. 11-17) on cases whose answer is known by construction."""

import numpy as np
import pytest

from activelo_dist.core.ais import (
    augment_points,
    augmentation_std,
    cost_full,
    cost_remain,
    cost_train,
    pair_seed,
    prediction_inconsistency,
    rotation_variance,
    sample_augmentations,
    scene_reconstruction,
    translation_variance,
    unaugment,
)
from activelo_dist.core.se3 import make_se3, rotation_angle, se3_inverse, so3_exp
from tests.helpers import small_pose


def test_equivariant_predictor_has_zero_inconsistency():
    """A predictor that returns the pose consistent with the augmented input gives PIL ~ 0."""
    T_true = small_pose(0.9, 0.05, 0.01, 0.002, -0.003, 0.04)
    rng = pair_seed(0, 1, "seqA", 3)
    T_aug = sample_augmentations(T_true, 0.5, 8, rng)
    # exact answer for the augmented pair: x_i = T_i_j x_j = T_i_j ΔT^-1 x_j'
    pred_aug = np.stack([T_true @ se3_inverse(A) for A in T_aug])
    T_hat = unaugment(pred_aug, T_aug)
    assert np.allclose(T_hat, T_true, atol=1e-12)
    pil, var_r, var_t = prediction_inconsistency(T_hat)
    assert pil < 1e-20 and var_r >= 0 and var_t >= 0


def test_inconsistent_predictor_has_positive_inconsistency():
    T_true = small_pose(0.9, 0.05, 0.0, 0.0, 0.0, 0.04)
    T_aug = sample_augmentations(T_true, 0.5, 8, pair_seed(0, 1, "s", 0))
    # a predictor that ignores the augmentation (always answers T_true) is inconsistent
    T_hat = unaugment(np.stack([T_true] * 8), T_aug)
    pil, var_r, var_t = prediction_inconsistency(T_hat)
    assert var_t > 1e-5 and var_r > 1e-8 and pil == pytest.approx(var_r + var_t)


def test_translation_variance_known_value():
    T = np.tile(np.eye(4), (4, 1, 1))
    T[:, 0, 3] = [1.0, -1.0, 1.0, -1.0]
    assert translation_variance(T) == pytest.approx(1.0)


def test_rotation_variance_known_value():
    a = 0.01
    T = np.stack([make_se3(so3_exp(np.array([0, 0, s * a])), np.zeros(3)) for s in (1, -1, 1, -1)])
    assert rotation_variance(T) == pytest.approx(a**2, rel=1e-6)


def test_augmentation_scale_follows_predicted_pose_and_is_seeded():
    T = small_pose(1.0, 0.0, 0.0, 0.0, 0.0, 0.1)
    std = augmentation_std(T, 0.5)
    assert std[0] == pytest.approx(0.5) and std[5] == pytest.approx(0.05)
    assert std[1] == pytest.approx(0.02)  # floor
    a = sample_augmentations(T, 0.5, 500, pair_seed(7, 2, "x", 1))
    b = sample_augmentations(T, 0.5, 500, pair_seed(7, 2, "x", 1))
    c = sample_augmentations(T, 0.5, 500, pair_seed(7, 2, "x", 2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.std(a[:, 0, 3]) == pytest.approx(0.5, rel=0.15)
    ang = rotation_angle(a[:, :3, :3])
    assert np.median(ang) < 0.2
    with pytest.raises(ValueError, match=r"\(0, 1\)"):
        augmentation_std(T, 1.5)


def test_augment_points_is_rigid():
    T = small_pose(0.3, 0.2, 0.1, 0.1, 0.2, 0.3)
    P = np.random.default_rng(0).normal(size=(50, 3))
    Q = augment_points(T, P)
    d0 = np.linalg.norm(P[:, None] - P[None], axis=-1)
    d1 = np.linalg.norm(Q[:, None] - Q[None], axis=-1)
    assert np.allclose(d0, d1)


def test_scene_reconstruction_is_mean_absolute():
    assert scene_reconstruction(np.array([0.1, -0.3, np.nan, 0.2])) == pytest.approx(0.2)
    assert scene_reconstruction(np.array([0.1, -3.0, 0.2]), max_residual=0.5) == pytest.approx(0.8 / 3)


def test_paper_cost_formulas():
    # paper: 69 sequences, 6 initial, +5 per round, 7 iterations
    assert cost_full(69) == 3450
    assert cost_train(6, 5, 7) == 6 * 15 + sum((6 + 5 * i) * 5 for i in range(1, 9))
    assert cost_remain(69, 6, 5, 7) == 63 + sum(63 - 5 * i for i in range(1, 8))
