"""The registration core of the net: the damped solve is unbiased, the dense refinement converges,
and evaluation starts every pair from the previous motion (constant velocity)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from activelo_dist.core.se3 import euler_to_rotation, make_se3
from activelo_dist.model.net import OdometryNet
from activelo_dist.model.solver import point_to_plane_step, solve_point_to_plane
from tests.test_model import make_pairs, scan_from, world_scene


def _scene_with_normals(rng, n=512, lever_m=60.0):
    """Points on planes up to ``lever_m`` from the sensor, with their plane normals (like a street)."""
    p = rng.uniform(-lever_m, lever_m, (n, 3))
    p[:, 2] = rng.uniform(-2, 4, n)
    n_ = rng.normal(size=(n, 3))
    n_[: n // 3] = [0, 0, 1]  # ground
    n_[n // 3 : 2 * n // 3, 2] *= 0.1  # walls
    n_ /= np.linalg.norm(n_, axis=1, keepdims=True)
    return p, n_


@pytest.mark.parametrize("speed_m", [0.5, 1.0, 1.5, 2.0, 2.5])
def test_one_step_recovers_perfect_correspondences_to_a_millimetre(speed_m):
    """q = T p exactly, lever arms to 60 m: one damped step must not shrink the translation."""
    rng = np.random.default_rng(int(speed_m * 10))
    p, n = _scene_with_normals(rng)
    T_true = make_se3(euler_to_rotation([0.002, -0.003, 0.02]), [speed_m, 0.05 * speed_m, 0.01])
    q = p @ T_true[:3, :3].T + T_true[:3, 3]
    dT = point_to_plane_step(torch.tensor(p[None]), torch.tensor(q[None]), torch.tensor(n[None]))[0].numpy()
    # one linearised step: the rotation's second-order term limits it, not the damping
    assert np.linalg.norm(dT[:3, 3] - T_true[:3, 3]) < 1e-3
    T2 = solve_point_to_plane(torch.tensor(p[None]), torch.tensor(q[None]), torch.tensor(n[None]), iterations=3)[0]
    np.testing.assert_allclose(T2.numpy(), T_true, atol=1e-6)
    # the old mean-diagonal damping shrank this very step by tens of percent (the bug): check the
    # test can see such a bias at all
    w = torch.ones(1, len(p), dtype=torch.float64)
    biased = point_to_plane_step(torch.tensor(p[None]) + 0, torch.tensor(q[None]), torch.tensor(n[None]), w, damping=1e-3 * 1e3)
    assert np.linalg.norm(biased[0, :3, 3].numpy() - T_true[:3, 3]) > 1e-3


def test_a_corridor_stays_finite_and_moves_nothing_along_its_axis():
    """Walls and ground parallel to x: motion along x is unobservable. The step stays finite,
    solves the observable part and does not invent motion along the axis."""
    rng = np.random.default_rng(3)
    n_pts = 400
    x = rng.uniform(-40, 40, n_pts)
    side = rng.integers(0, 3, n_pts)
    p = np.c_[x, np.where(side == 0, -4.0, np.where(side == 1, 4.0, rng.uniform(-4, 4, n_pts))),
              np.where(side == 2, -1.7, rng.uniform(-1.7, 3, n_pts))]
    n = np.zeros_like(p)
    n[side == 0, 1], n[side == 1, 1], n[side == 2, 2] = 1.0, -1.0, 1.0
    q = p + np.array([0.0, 0.3, 0.05])  # a lateral and a vertical shift (observable)
    T = solve_point_to_plane(torch.tensor(p[None]), torch.tensor(q[None]), torch.tensor(n[None]), iterations=3)[0]
    assert torch.isfinite(T).all()
    t = T[:3, 3].numpy()
    assert abs(t[1] - 0.3) < 1e-3 and abs(t[2] - 0.05) < 1e-3
    assert abs(t[0]) < 1e-3
    # all-zero weights: finite, identity
    T0 = solve_point_to_plane(torch.tensor(p[None]), torch.tensor(q[None]), torch.tensor(n[None]),
                              torch.zeros(1, n_pts, dtype=torch.float64))[0]
    assert torch.isfinite(T0).all()
    np.testing.assert_allclose(T0.numpy(), np.eye(4), atol=1e-6)


def test_dense_refinement_converges_on_a_2m_motion_from_identity():
    """An untrained net (weights ~ uniform) with the dense refinement registers a 2 m, 4 deg pair
    from the identity; without the refinement (sample-to-sample only) it does not."""
    rng = np.random.default_rng(7)
    world = world_scene(70, n=60000)
    M = make_se3(euler_to_rotation([0.0, 0.0, np.radians(4.0)]), [2.0, 0.2, 0.0])
    tgt_dense = scan_from(world, np.eye(4), 20000, 1)
    src = scan_from(world, M, 512, 2)
    tgt = tgt_dense[rng.choice(len(tgt_dense), 512, replace=False)]
    from activelo_dist.model.net import estimate_normals

    d = torch.tensor(tgt_dense[None])
    dn = estimate_normals(d)
    torch.manual_seed(0)
    net = OdometryNet(dense_iterations=10).eval()
    with torch.no_grad():
        out = net(torch.tensor(src[None]), torch.tensor(tgt[None]), tgt_dense_xyz=d, tgt_dense_normals=dn)
    err = np.linalg.norm(out["T"][0, :3, 3].numpy() - M[:3, 3])
    assert err < 0.05, err
    torch.manual_seed(0)
    sparse = OdometryNet(dense_iterations=0).eval()
    with torch.no_grad():
        e0 = np.linalg.norm(sparse(torch.tensor(src[None]), torch.tensor(tgt[None]))["T"][0, :3, 3].numpy() - M[:3, 3])
    assert e0 > 2 * err


def test_initial_pose_is_where_the_net_starts():
    S, T, nS, nT, G = make_pairs(2, 256, seed=5)
    torch.manual_seed(0)
    net = OdometryNet(levels=2, dense_iterations=0).eval()
    with torch.no_grad():
        a = net(S, T, nS, nT)["T"]
        b = net(S, T, nS, nT, T_init=G)["T"]
    assert not torch.allclose(a, b)
    # starting at the truth, the (untrained, sample-to-sample) net ends nearer to it than from identity
    err_a = (a[:, :3, 3] - G[:, :3, 3]).norm(dim=-1)
    err_b = (b[:, :3, 3] - G[:, :3, 3]).norm(dim=-1)
    assert float(err_b.mean()) < float(err_a.mean())


def test_evaluation_passes_constant_velocity_to_the_net(tmp_path, monkeypatch):
    """`evaluate` calls predict_sequence with the configured init (constant velocity by default)."""
    from activelo_dist.config import load_config
    from activelo_dist.model import infer
    from activelo_dist.pipeline import evaluate as ev

    seen = {}

    def fake_predict_sequence(model, meta, root, sequence_id, cache, **kw):
        seen.update(kw)
        return np.stack([np.eye(4)] * 2)

    monkeypatch.setattr(infer, "predict_sequence", fake_predict_sequence)
    monkeypatch.setattr(ev, "_load_model", lambda path: (None, {"preprocess": {}}))
    from pathlib import Path

    ck = Path(__file__).resolve().parents[1] / "models" / "synthetic-benchmark.pt"  # a real checkpoint: checked up front
    cfg = load_config([], [f"storage.root={tmp_path}"])
    pred = ev.checkpoint_predictor(cfg, ck)
    assert pred.init == "constant_velocity"
    ev.predict_poses(pred, str(tmp_path), "00")
    assert seen["init"] == "constant_velocity"
    cfg_id = load_config([], [f"storage.root={tmp_path}", "model.init=identity"])
    ev.predict_poses(ev.checkpoint_predictor(cfg_id, ck), str(tmp_path), "00")
    assert seen["init"] == "identity"


def test_paper_scale_net_runs_forward_and_backward_on_cpu():
    """configs/paper_scale.yaml's net (8192 points, 4 levels, 64 features) at batch 1 on CPU, with
    a dense target: finite loss, gradients on every parameter (the GPU path is the same code)."""
    from pathlib import Path

    from activelo_dist.config import load_config
    from activelo_dist.model.loss import loss_params, odometry_loss
    from activelo_dist.model.net import build_model, estimate_normals

    cfg = load_config([Path(__file__).resolve().parents[1] / "configs" / "paper_scale.yaml"])
    assert cfg.preprocessing.n_points == 8192 and cfg.model.levels == 4
    rng = np.random.default_rng(0)
    world = world_scene(90, n=60000)
    M = make_se3(euler_to_rotation([0.0, 0.0, 0.02]), [1.0, 0.0, 0.0])
    tgt_dense = torch.tensor(scan_from(world, np.eye(4), 30000, 1)[None])
    src = torch.tensor(scan_from(world, M, 8192, 2)[None])
    tgt = tgt_dense[:, rng.choice(tgt_dense.shape[1], 8192, replace=False)]
    torch.manual_seed(0)
    net = build_model(cfg.model)
    out = net(src, tgt, tgt_dense_xyz=tgt_dense, tgt_dense_normals=estimate_normals(tgt_dense))
    loss, stats = odometry_loss(out, tgt, loss_params(cfg.train))
    loss.backward()
    assert torch.isfinite(loss)
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing
    assert float(np.linalg.norm(out["T"][0, :3, 3].detach().numpy() - M[:3, 3])) < 0.2
