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
    score_pairs,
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
    T = np.stack([small_pose(0.3, 0.2, 0.1, 0.1, 0.2, 0.3), small_pose(-0.5, 0.0, 0.2, 0.0, 0.0, -0.2)])
    P = np.random.default_rng(0).normal(size=(50, 3))
    Q = augment_points(P, T)  # [2, 50, 3]
    assert Q.shape == (2, 50, 3)
    d0 = np.linalg.norm(P[:, None] - P[None], axis=-1)
    for k in range(2):
        assert np.allclose(np.linalg.norm(Q[k][:, None] - Q[k][None], axis=-1), d0)
        assert np.allclose(Q[k], P @ T[k, :3, :3].T + T[k, :3, 3])


# ---- Eq. 11-16 in one call, on plain [N, 3] clouds --------------------------------------------------
def _kabsch(src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    cs, ct = src.mean(0), tgt.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (tgt - ct))
    R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return make_se3(R, ct - R @ cs)


def _nearest_residuals(src: np.ndarray, tgt: np.ndarray, T: np.ndarray) -> np.ndarray:
    """|distance| of each moved source point to its nearest target point (a stand-in for point-to-plane)."""
    p = src @ T[:3, :3].T + T[:3, 3]
    return np.min(np.linalg.norm(p[:, None] - tgt[None], axis=-1), axis=1)


def test_score_pairs_on_plain_clouds_reads_the_equations():
    """``score_pairs`` with a plain ``predict(src, tgt)``: an equivariant model (Kabsch on exact
    correspondences) has PIL 0 and SRL 0; one that ignores its input has PIL ~1 per term once
    normalised, and a wrong constant pose a large SRL. Rows follow the pairs' order."""
    rng = np.random.default_rng(3)
    T_true = [small_pose(0.8, 0.1, 0.02, 0.01, -0.01, 0.05), small_pose(1.5, -0.2, 0.0, 0.0, 0.02, -0.1)]
    src = [rng.normal(scale=5.0, size=(80, 3)) for _ in T_true]  # Q_{i+1}
    tgt = [s @ T[:3, :3].T + T[:3, 3] for s, T in zip(src, T_true, strict=True)]  # Q_i

    def kabsch(srcs, tgts):
        return np.stack([_kabsch(s, t) for s, t in zip(srcs, tgts, strict=True)])

    def seeds():
        return [pair_seed(0, 1, "seq", k) for k in range(len(src))]

    rows = score_pairs(kabsch, _nearest_residuals, src, tgt, seeds(), 0.5, 8)
    assert [sorted(r) for r in rows] == [["pil", "pred_t_m", "srl", "var_r", "var_t"]] * 2
    for r, T in zip(rows, T_true, strict=True):
        assert r["pil"] < 1e-12 and r["srl"] < 1e-9
        assert r["pred_t_m"] == pytest.approx(np.linalg.norm(T[:3, 3]))

    calls = []

    def constant(srcs, tgts):  # answers the first pair's true pose whatever it is shown
        calls.append(len(srcs))
        return np.repeat(T_true[0][None], len(srcs), 0)

    rows = score_pairs(constant, _nearest_residuals, src, tgt, seeds(), 0.5, 32)
    assert calls == [2, 64]  # one call for the pairs, one for all their augmentations
    assert 0.3 < rows[0]["pil"] < 4.0  # ~1 per term: as inconsistent as the augmentations themselves
    assert rows[0]["srl"] < 1e-9 and rows[1]["srl"] > 0.1
    raw = score_pairs(constant, _nearest_residuals, src, tgt, seeds(), 0.5, 32, normalise=False)
    assert raw[0]["pil"] == pytest.approx(raw[0]["var_r"] + raw[0]["var_t"])  # Eq. 16 as is
    assert raw[0]["var_t"] == rows[0]["var_t"] and raw[0]["var_r"] == rows[0]["var_r"]
    capped = score_pairs(constant, _nearest_residuals, src, tgt, seeds(), 0.5, 4, max_residual=0.05)
    assert capped[1]["srl"] <= 0.05


def test_scene_reconstruction_is_mean_absolute():
    assert scene_reconstruction(np.array([0.1, -0.3, np.nan, 0.2])) == pytest.approx(0.2)
    assert scene_reconstruction(np.array([0.1, -3.0, 0.2]), max_residual=0.5) == pytest.approx(0.8 / 3)


def test_paper_cost_formulas_give_the_papers_table():
    """Table "Comparison of training efficiency": 100 % = 3450, ActiveLO training 1000 + inference 336
    = 1336, with Num(S_total) = 69, Num(S_init) = 6, h = 5. The table's figures are the formulas at
    iter = 6; the text's iter = 7 gives 1230 and 364 (by hand: 6·15 + 5·(11+16+...+46) = 90 + 5·228;
    63 + (58+53+...+28) = 63 + 301)."""
    assert cost_full(69) == 3450
    assert cost_train(6, 5, 6) == 1000 and cost_remain(69, 6, 5, 6) == 336
    assert cost_train(6, 5, 6) + cost_remain(69, 6, 5, 6) == 1336
    assert cost_train(6, 5, 7) == 1230 and cost_remain(69, 6, 5, 7) == 364
