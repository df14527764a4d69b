"""The training loss's planarity weights and its points of the whole source scan."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from activelo_dist.config import LossParams
from activelo_dist.model.augment import augment_source
from activelo_dist.model.loss import huber, odometry_loss, point_to_plane_terms, robust_term
from activelo_dist.model.pairs import strided
from activelo_dist.model.solver import transform

torch.set_num_threads(1)


def _half_planar_target(seed: int = 0, n: int = 2000):
    """A target whose left half is a plane (planarity 1, normal +z) and whose right half is clutter
    (random normals, planarity 0); a source of points near both halves, off the plane by 2-6 cm."""
    rng = np.random.default_rng(seed)
    tgt = np.c_[rng.uniform(-10, 10, (n, 2)), np.zeros(n)]
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    right = tgt[:, 0] > 0
    tgt[right, 2] = rng.uniform(-0.3, 0.3, right.sum())
    rnd = rng.normal(size=(right.sum(), 3))
    normals[right] = rnd / np.linalg.norm(rnd, axis=1, keepdims=True)
    plan = np.where(right, 0.0, 1.0)
    src = np.c_[rng.uniform(-9, 9, (400, 2)), rng.uniform(0.02, 0.06, 400)]
    f = lambda a: torch.as_tensor(a[None], dtype=torch.float32)  # noqa: E731
    return f(src), f(tgt), f(normals), torch.as_tensor(plan[None], dtype=torch.float32)


def _out(src, tgt, normals, plan):
    T = torch.eye(4, dtype=torch.float64)[None]
    return {"levels": [T], "src_levels": [src], "weights": [torch.ones(1, src.shape[1])], "T": T,
            "tgt_dense_xyz": tgt, "tgt_dense_normals": normals, "tgt_trees": None, "tgt_dense_planarity": plan}


def test_planarity_weights_count_only_terms_whose_target_point_defines_a_plane():
    src, tgt, normals, plan = _half_planar_target()
    lp = LossParams(planarity_weighted=True)
    loss, _ = odometry_loss(_out(src, tgt, normals, plan), tgt, lp)
    # by hand: the Huber terms of the source points whose nearest target point is planar
    r, dist, idx = point_to_plane_terms(src, tgt, normals, torch.eye(4, dtype=torch.float64)[None], return_index=True)
    keep = plan[0, idx[0]] > 0
    assert 0 < int(keep.sum()) < src.shape[1]
    h = huber(r[0], lp.huber_delta_m)
    expected = float(h[keep].mean())
    assert abs(float(loss) - expected) < 1e-6
    # ... and the clutter's terms do count without the weights
    plain, _ = odometry_loss(_out(src, tgt, normals, plan), tgt, LossParams(planarity_weighted=False))
    assert abs(float(plain) - float(h.mean())) < 1e-6
    assert abs(float(plain) - expected) > 1e-3


def test_loss_points_replace_each_levels_sample_and_carry_the_gradient():
    src, tgt, normals, plan = _half_planar_target(seed=1)
    extra = torch.as_tensor(np.c_[np.random.default_rng(2).uniform(-9, -1, (300, 2)), np.full(300, 0.5)][None],
                            dtype=torch.float32)
    T = torch.eye(4, dtype=torch.float64)[None].requires_grad_(True)
    out = _out(src, tgt, normals, plan)
    out["levels"] = [T]
    lp = LossParams(planarity_weighted=True, max_corr_dist_m=2.0, source_planarity_weighted=False)
    loss, _ = odometry_loss(out, tgt, lp, src_loss_xyz=extra)
    # every extra point sits 0.5 m above the plane: Huber(0.5) each
    assert abs(float(loss.detach()) - float(huber(torch.tensor(0.5), lp.huber_delta_m))) < 1e-5
    loss.backward()
    assert T.grad is not None and float(T.grad[0, 2, 3]) > 0  # moving the points up costs more


def test_the_source_augmentation_moves_the_loss_points_with_the_scan():
    rng = np.random.default_rng(3)
    dense = rng.uniform(-20, 20, (5000, 3)).astype(np.float32)
    sample = dense[:512]
    T_gt = torch.as_tensor(np.eye(4)[None])
    T_gt[0, :3, 3] = torch.tensor([1.0, 0.2, 0.0])
    batch = {"src_xyz": torch.from_numpy(sample[None]), "src_normals": torch.zeros(1, 512, 3),
             "src_loss_xyz": torch.from_numpy(strided(dense, 2048)[None]), "T_gt": T_gt}
    aug = augment_source(batch, np.random.default_rng(4), 5.0, 0.3)
    assert not torch.allclose(aug["src_loss_xyz"], batch["src_loss_xyz"])
    # the true pose maps both the moved sample and the moved loss points to where they were mapped before
    for key in ("src_xyz", "src_loss_xyz"):
        before = transform(batch["T_gt"], batch[key].double())
        after = transform(aug["T_gt"], aug[key].double())
        assert torch.allclose(before, after, atol=1e-4), key


def test_strided_spans_the_whole_scan_and_repeats_rows_of_a_short_one():
    a = np.arange(10)[:, None]
    assert strided(a, 4)[:, 0].tolist() == [0, 3, 6, 9]
    assert len(strided(a, 25)) == 25 and set(strided(a, 25)[:, 0]) == set(range(10))


def test_source_planarity_weights_count_each_term_by_its_source_point_too():
    src, tgt, normals, plan = _half_planar_target(seed=5)
    extra = torch.as_tensor(np.c_[np.random.default_rng(6).uniform(-9, -1, (300, 2)),
                                  np.random.default_rng(7).uniform(0.01, 0.2, 300)][None], dtype=torch.float32)
    sp = torch.as_tensor(np.random.default_rng(8).uniform(0.0, 1.0, (1, 300)), dtype=torch.float32)
    lp = LossParams(planarity_weighted=True, source_planarity_weighted=True)
    loss, _ = odometry_loss(_out(src, tgt, normals, plan), tgt, lp, src_loss_xyz=extra, src_loss_planarity=sp)
    # by hand: Huber terms weighted by target planarity x source planarity, a weighted mean
    r, dist, idx = point_to_plane_terms(extra, tgt, normals, torch.eye(4, dtype=torch.float64)[None], return_index=True)
    h = torch.where(dist[0] <= lp.max_corr_dist_m, huber(r[0], lp.huber_delta_m),
                    huber(torch.tensor(lp.max_corr_dist_m), lp.huber_delta_m))
    w = plan[0, idx[0]] * sp[0]
    expected = float((w * h).sum() / w.sum())
    assert abs(float(loss) - expected) < 1e-6
    # the source weights change the value (the points sit at different heights)
    target_only, _ = odometry_loss(_out(src, tgt, normals, plan), tgt,
                                   LossParams(planarity_weighted=True, source_planarity_weighted=False), src_loss_xyz=extra)
    assert abs(float(target_only) - expected) > 1e-4


def test_source_planarity_weights_need_the_loss_points_planarity_and_skip_the_levels_own_samples():
    src, tgt, normals, plan = _half_planar_target(seed=9)
    extra = src[:, :100].clone()
    lp = LossParams(source_planarity_weighted=True)
    with pytest.raises(ValueError, match="source_planarity_weighted"):
        odometry_loss(_out(src, tgt, normals, plan), tgt, lp, src_loss_xyz=extra)
    # without loss points the levels' own samples count by their target points only
    with_src, _ = odometry_loss(_out(src, tgt, normals, plan), tgt, lp)
    target_only, _ = odometry_loss(_out(src, tgt, normals, plan), tgt, LossParams(source_planarity_weighted=False))
    assert float(with_src) == float(target_only)


def test_the_pair_loader_carries_the_loss_points_planarity(tmp_path):
    from activelo_dist.config import NetParams
    from activelo_dist.model.pairs import PairLoader

    dense = np.random.default_rng(10).uniform(-20, 20, (5000, 3)).astype(np.float32)
    planarity = np.linspace(0, 1, 5000, dtype=np.float32)

    class _Cache:  # a prepared scan as ScanCache.get returns it
        def get(self, root, sid, frame):
            return {"xyz": dense[:512], "normals": np.tile(np.float32([0, 0, 1]), (512, 1)), "dense_xyz": dense,
                    "dense_normals": np.tile(np.float32([0, 0, 1]), (5000, 1)), "dense_planarity": planarity}

    loader = PairLoader(_Cache(), NetParams(), loss_points=256)
    b = loader.batch(["r"], ["s"], [1], [0])
    assert b["src_loss_planarity"].shape == (1, 256)
    assert np.allclose(b["src_loss_planarity"][0].numpy(), strided(planarity, 256))


def test_robust_term_is_the_huber_without_redescend_and_saturates_with_it():
    r = torch.linspace(0.0, 3.0, 301)
    assert torch.equal(robust_term(r, 0.05, 0.0), huber(r, 0.05))
    rd = robust_term(r, 0.05, 0.1)
    assert bool((rd[1:] > rd[:-1]).all())  # monotone: a larger residual never costs less
    assert float(rd.max()) < 0.1  # saturates at the scale
    small = r < 0.01
    assert torch.allclose(rd[small], huber(r[small], 0.05), rtol=0.1, atol=1e-6)  # ~ the Huber near 0


def _wall_with_a_vehicle():
    """A wall (the plane x = 0, normal +x) and source points on it, plus a cluster 1 m in front of the
    wall (a vehicle that moved with the sensor: residual 1 m under the true pose, the identity)."""
    rng = np.random.default_rng(5)
    tgt = np.c_[np.zeros(3000), rng.uniform(-10, 10, 3000), rng.uniform(0, 3, 3000)]
    normals = np.tile([1.0, 0.0, 0.0], (3000, 1))
    static = np.c_[np.zeros(400), rng.uniform(-9, 9, 400), rng.uniform(0.2, 2.8, 400)]
    vehicle = np.c_[np.ones(100), rng.uniform(-1, 1, 100), rng.uniform(0.5, 1.5, 100)]
    f = lambda a: torch.as_tensor(a[None], dtype=torch.float32)  # noqa: E731
    return f(np.r_[static, vehicle]), f(tgt), f(normals), torch.ones(1, 3000)


@pytest.mark.parametrize("redescend", [0.0, 0.1])
def test_the_redescending_loss_lets_the_static_structure_hold_the_true_pose(redescend):
    src, tgt, normals, plan = _wall_with_a_vehicle()
    T = torch.eye(4, dtype=torch.float64)[None].requires_grad_(True)
    out = _out(src, tgt, normals, plan)
    out["levels"] = [T]
    lp = LossParams(planarity_weighted=True, max_corr_dist_m=2.0, source_planarity_weighted=False,
                    redescend_scale_m=redescend)
    loss, _ = odometry_loss(out, tgt, lp)
    loss.backward()
    pull = float(T.grad[0, 0, 3])  # d loss / d x at the true pose: the vehicle's pull (the wall's is 0)
    # the Huber's pull: 100 of 500 terms at slope 1 / 0.05 m -> dL/dx = (100 / 500) * 1
    if redescend == 0.0:
        assert pull == pytest.approx(0.2, rel=0.02)
    else:  # slope s^2 / (s + H)^2 of it at H = 0.975 m: < 1 % of the Huber's
        assert 0 < pull < 0.002

