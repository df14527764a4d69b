"""The odometry net, its solver, loss and inference API (CPU, one thread)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from activelo_dist.config import load_config
from activelo_dist.core.se3 import euler_to_rotation, make_se3, se3_inverse, so3_exp, transform_points
from activelo_dist.data.kitti import write_scan, write_sequence_meta
from activelo_dist.model.infer import load_checkpoint, predict_pair, predict_pairs, predict_sequence
from activelo_dist.model.loss import LossParams, odometry_loss, point_to_plane_terms, pose_error
from activelo_dist.model.net import (
    NetParams,
    OdometryNet,
    collate_graphs,
    estimate_normals,
    level_sizes,
    model_params,
    neighbour_max,
    pyramid_graphs,
    pyramid_graphs_torch,
    scan_graphs,
)
from activelo_dist.model.solver import so3_exp as so3_exp_torch
from activelo_dist.model.solver import solve_point_to_plane

torch.set_num_threads(1)


# ---------------------------------------------------------------------------------------------
# synthetic scenes: a ground plane and boxes, scanned from two poses with independent sampling
# ---------------------------------------------------------------------------------------------
def world_scene(seed: int, n: int = 20000, extent: float = 35.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = n // 3
    parts = [np.c_[rng.uniform(-extent, extent, (k, 2)), rng.normal(-1.7, 0.01, k)]]
    nb = 20
    per = (n - k) // nb
    for _ in range(nb):
        c = rng.uniform(-0.8 * extent, 0.8 * extent, 2)
        s = np.r_[rng.uniform(1, 6, 2), rng.uniform(1.5, 6)]
        face = rng.integers(0, 5, per)
        u = rng.uniform(-0.5, 0.5, (per, 3))
        u[np.arange(per), np.array([0, 0, 1, 1, 2])[face]] = np.array([-0.5, 0.5, -0.5, 0.5, 0.5])[face]
        pts = u * s
        pts[:, :2] += c
        pts[:, 2] += -1.7 + s[2] / 2
        parts.append(pts)
    return np.vstack(parts)


def scan_from(world: np.ndarray, T_world_lidar: np.ndarray, n: int, seed: int, max_range: float = 30.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = transform_points(se3_inverse(T_world_lidar), world)
    r = np.linalg.norm(p, axis=1)
    p = p[(r < max_range) & (r > 1.0)]
    p = p[rng.choice(len(p), min(n, len(p)), replace=False)]
    return (p + rng.normal(0, 0.01, p.shape)).astype(np.float32)


def random_motion(rng: np.random.Generator) -> np.ndarray:
    t = np.array([rng.uniform(0.3, 1.2), rng.normal(0, 0.1), rng.normal(0, 0.02)])
    a = np.array([rng.normal(0, 0.005), rng.normal(0, 0.005), rng.normal(0, 0.04)])
    return make_se3(euler_to_rotation(a), t)


def make_pairs(n_pairs: int, n_points: int, seed: int):
    """``src`` = later frame j (pose T_i_j in frame i), ``tgt`` = earlier frame i at the origin."""
    rng = np.random.default_rng(seed)
    S, T, G = [], [], []
    for k in range(n_pairs):
        world = world_scene(seed * 1000 + k // 4)
        M = random_motion(rng)
        T.append(scan_from(world, np.eye(4), n_points, int(rng.integers(1 << 31))))
        S.append(scan_from(world, M, n_points, int(rng.integers(1 << 31))))
        G.append(M)
    S = torch.tensor(np.stack(S))
    T = torch.tensor(np.stack(T))
    return S, T, estimate_normals(S), estimate_normals(T), torch.tensor(np.stack(G))


def small_net(**kw) -> OdometryNet:
    torch.manual_seed(0)
    return OdometryNet(**{"levels": 3, "feature_dim": 16, "knn": 8, "corr_knn": 8, **kw})


# ---------------------------------------------------------------------------------------------
# solver
# ---------------------------------------------------------------------------------------------
def test_solver_recovers_a_known_motion_exactly():
    rng = np.random.default_rng(0)
    p = rng.uniform(-20, 20, (2, 300, 3))
    n = rng.normal(size=(2, 300, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    T_true = np.stack([make_se3(euler_to_rotation([0.01, -0.02, 0.05]), [0.8, -0.1, 0.05]),
                       make_se3(euler_to_rotation([0.0, 0.01, -0.03]), [-0.3, 0.4, 0.0])])
    q = np.einsum("bij,bnj->bni", T_true[:, :3, :3], p) + T_true[:, None, :3, 3]
    w = rng.uniform(0.2, 1.0, (2, 300))
    T = solve_point_to_plane(torch.tensor(p), torch.tensor(q), torch.tensor(n), torch.tensor(w), damping=0.0,
                             iterations=6).numpy()
    np.testing.assert_allclose(T, T_true, atol=1e-9)
    # One linearised step is already close for a small motion, but not exact.
    T1 = solve_point_to_plane(torch.tensor(p), torch.tensor(q), torch.tensor(n), None, damping=0.0, iterations=1).numpy()
    err1 = np.abs(T1 - T_true).max()
    assert 1e-9 < err1 < 0.05


def test_solver_damping_keeps_a_degenerate_system_finite():
    """All normals along z: x/y/yaw are unobservable; damping gives zero motion there, no NaN."""
    rng = np.random.default_rng(1)
    p = torch.tensor(rng.uniform(-10, 10, (1, 100, 3)))
    p[..., 2] = -1.7
    n = torch.zeros_like(p)
    n[..., 2] = 1.0
    q = p.clone()
    q[..., 2] += 0.1
    T = solve_point_to_plane(p, q, n, None, damping=1e-3, iterations=2)
    assert torch.isfinite(T).all()
    assert abs(float(T[0, 2, 3]) - 0.1) < 1e-3
    assert abs(float(T[0, 0, 3])) < 1e-4 and abs(float(T[0, 1, 3])) < 1e-4


def test_so3_exp_matches_core_and_has_finite_gradient_at_zero():
    w = np.array([[0.0, 0.0, 0.0], [1e-5, -2e-5, 3e-5], [0.3, -0.2, 0.1], [1.0, 2.0, -0.5]])
    np.testing.assert_allclose(so3_exp_torch(torch.tensor(w)).numpy(), so3_exp(w), atol=1e-12)
    z = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    so3_exp_torch(z).sum().backward()
    assert torch.isfinite(z.grad).all()


# ---------------------------------------------------------------------------------------------
# net
# ---------------------------------------------------------------------------------------------
def test_output_is_a_valid_se3_and_levels_compose():
    S, T, nS, nT, _ = make_pairs(3, 256, seed=3)
    out = small_net()(S, T, nS, nT)
    Tp = out["T"].detach().numpy()
    assert Tp.shape == (3, 4, 4) and out["T"].dtype == torch.float64
    R = Tp[:, :3, :3]
    np.testing.assert_allclose(R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    np.testing.assert_array_equal(Tp[:, 3], np.broadcast_to([0, 0, 0, 1.0], (3, 4)))
    # three pyramid levels, then the dense refinement's pose as the finest "level"
    assert len(out["levels"]) == 4 and torch.equal(out["levels"][-1], out["T"])
    assert [w.shape[1] for w in out["weights"]] == level_sizes(256, 3, 0.5, 32) + [256] == [64, 128, 256, 256]
    assert all(((w > 0) & (w < 1)).all() for w in out["weights"])
    steps = small_net(coarse_steps=1, refine_steps=2)(S, T, nS, nT)
    assert [w.shape[1] for w in steps["weights"]] == [64, 64, 128, 256, 256, 256, 256]
    plain = small_net(dense_iterations=0)(S, T, nS, nT)
    assert [w.shape[1] for w in plain["weights"]] == [64, 128, 256]


def test_gradients_reach_every_parameter():
    S, T, nS, nT, G = make_pairs(2, 256, seed=4)
    net = small_net(edge_levels=2, coarse_steps=1, refine_steps=1)  # edge + point-wise layers, extra steps
    out = net(S, T, nS, nT)
    loss, _ = odometry_loss(out, T, LossParams(supervised_weight=0.5), G)
    loss.backward()
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert float(p.grad.abs().sum()) > 0, f"{name} gets no gradient"


def test_given_graphs_give_the_same_result_as_internal_ones():
    S, T, nS, nT, _ = make_pairs(2, 256, seed=5)
    net = small_net().eval()
    p = net.params
    gs = collate_graphs([pyramid_graphs(x.numpy(), p) for x in S])
    gt = collate_graphs([pyramid_graphs(x.numpy(), p) for x in T])
    with torch.no_grad():
        a = net(S, T, nS, nT)["T"]
        b = net(S, T, nS, nT, gs, gt)["T"]
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)


@pytest.mark.parametrize("n_points, levels", [(64, 2), (256, 2), (1000, 3), (2048, 4)])
def test_scan_graphs_are_the_graphs_the_net_builds(n_points, levels):
    """``scan_graphs`` (one tree per level, reused for the finer level's parents) gives exactly the
    graphs of ``pyramid_graphs_torch`` on a batch of one, on the k-d tree and the dense paths alike."""
    p = NetParams(levels=levels, min_level_points=8)
    xyz = np.random.default_rng(n_points).normal(0, 10, (n_points, 3)).astype(np.float32)
    a, b = scan_graphs(xyz, p), pyramid_graphs_torch(torch.from_numpy(xyz)[None], p)
    for key in ("knn", "up"):
        assert len(a[key]) == len(b[key]) == levels
        for x, y in zip(a[key], b[key], strict=True):
            assert x.dtype == y.dtype and torch.equal(x, y), key


def test_stopped_pairs_reuse_their_neighbours_with_the_same_result(monkeypatch):
    """At inference a pair that stopped keeps its pose, so its dense neighbours are reused instead of
    re-found: the poses equal, bit for bit, those with every row queried every iteration, and
    fewer rows are queried when the pairs stop at different iterations."""
    import activelo_dist.model.net as net_mod

    S, T, nS, nT, _ = make_pairs(6, 256, seed=3)
    D = torch.tensor(np.stack([scan_from(world_scene(3000 + k // 4), np.eye(4), 2048, 77 + k) for k in range(6)]))
    net = small_net(dense_iterations=12, dense_tol_m=5e-3, dense_tol_rad=5e-3).eval()
    queried: list[int] = []
    real = net_mod.nearest_neighbours

    def counting(query, ref, trees=None, max_dist=None):
        queried.append(query.shape[0])
        return real(query, ref, trees, max_dist)

    monkeypatch.setattr(net_mod, "nearest_neighbours", counting)
    with torch.no_grad():
        reused = net(S, T, nS, nT, tgt_dense_xyz=D)["T"]
        n_reused = sum(queried)
        queried.clear()
        monkeypatch.setattr(net_mod, "_dense_neighbours", lambda q, r, trees, *_: counting(q, r, trees))
        every = net(S, T, nS, nT, tgt_dense_xyz=D)["T"]
    assert torch.equal(reused, every)
    assert n_reused < sum(queried), (n_reused, queried)


def test_neighbour_max_is_the_same_with_and_without_a_gradient():
    """The inference path (a plain max) gives the values of the training path (arg-max, then one
    gather); the training path's gradient reaches each winner once per (point, channel)."""
    g = torch.Generator().manual_seed(2)
    x = torch.randint(0, 5, (2, 40, 6), generator=g).float()  # small integers: many ties
    idx = torch.randint(0, 40, (2, 8, 30), generator=g)
    with torch.no_grad():
        fast = neighbour_max(x, idx)
    xg = x.clone().requires_grad_(True)
    slow = neighbour_max(xg, idx)
    assert torch.equal(fast, slow.detach())
    assert torch.equal(fast, torch.stack([x[b][idx[b]].amax(0) for b in range(2)]))
    slow.sum().backward()
    assert float(xg.grad.sum()) == 2 * 30 * 6


def test_pruned_dense_search_gives_the_same_poses(monkeypatch):
    """``prune_far`` stops the dense iterations' tree searches at the gate: the poses are the same bit
    for bit, although some points had no target point within the gate (so the bound did prune)."""
    import activelo_dist.model.net as net_mod

    S, T, nS, nT, _ = make_pairs(4, 256, seed=5)
    D = torch.tensor(np.stack([scan_from(world_scene(5000), np.eye(4), 2048, 91 + k) for k in range(4)]))
    net = small_net(dense_iterations=6, dense_max_corr_m=0.3).eval()
    far: list[float] = []
    real = net_mod.nearest_neighbours

    def watching(query, ref, trees=None, max_dist=None):
        idx, dist = real(query, ref, trees, max_dist)
        far.append(float(torch.isinf(dist).float().mean()))
        return idx, dist

    monkeypatch.setattr(net_mod, "nearest_neighbours", watching)
    with torch.no_grad():
        plain = net(S, T, nS, nT, tgt_dense_xyz=D)["T"]
        assert max(far) == 0.0
        pruned = net(S, T, nS, nT, tgt_dense_xyz=D, prune_far=True)["T"]
    assert torch.equal(plain, pruned)
    assert max(far) > 0.01, far


def test_training_drives_loss_down_and_pose_error_below_identity():
    """A few hundred steps on synthetic pairs: the loss falls, the held-out pose error falls below
    the untrained net's and far below the identity's (which is the motion itself)."""
    S, T, nS, nT, G = make_pairs(32, 384, seed=6)
    Se, Te, nSe, nTe, Ge = make_pairs(8, 384, seed=7)
    torch.manual_seed(0)
    net = OdometryNet(**model_params(load_config().model).model_dump())  # the CPU default
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, betas=(0.9, 0.99))
    lp = LossParams()

    def held_out():
        with torch.no_grad():
            dt, dr = pose_error(net(Se, Te, nSe, nTe)["T"], Ge)
        return float(dt.mean()), float(dr.mean())

    t_init, _ = held_out()
    rng = np.random.default_rng(0)
    losses = []
    for _ in range(200):
        b = torch.as_tensor(rng.choice(len(S), 4, replace=False))
        loss, _ = odometry_loss(net(S[b], T[b], nS[b], nT[b]), T[b], lp, G[b])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    t_end, r_end = held_out()
    t_identity = float(pose_error(torch.eye(4, dtype=torch.float64).expand(8, 4, 4), Ge)[0].mean())
    print(f"held-out translation error: identity {t_identity:.3f}, untrained {t_init:.3f}, trained {t_end:.3f} m")
    assert np.mean(losses[-40:]) < np.mean(losses[:20])
    assert t_end < 0.8 * t_init, (t_init, t_end)
    assert t_end < 0.35 * t_identity, (t_identity, t_end)


def test_point_to_plane_residuals_measure_the_offset_along_the_normal():
    rng = np.random.default_rng(8)
    tgt = np.c_[rng.uniform(-10, 10, (500, 2)), np.full(500, -1.7)]
    n = np.tile([0.0, 0.0, 1.0], (500, 1))
    src = tgt[:200] + [0.0, 0.0, 0.25]
    T = torch.eye(4, dtype=torch.float64)
    S, Q, N = torch.tensor(src)[None], torch.tensor(tgt)[None], torch.tensor(n)[None]
    r = point_to_plane_terms(S, Q, N, T[None])[0]  # the loss's and the SRL's residuals
    assert r.shape == (1, 200)
    np.testing.assert_allclose(r.numpy(), 0.25, atol=1e-5)
    T_fix = torch.tensor(make_se3(np.eye(3), [0.0, 0.0, -0.25]))
    assert float(point_to_plane_terms(S, Q, N, T_fix[None])[0].max()) < 1e-5


def test_residuals_of_the_true_pose_are_smaller_than_of_its_inverse():
    """The convention: T = T_tgt_src maps the source (later frame) onto the target (earlier frame)."""
    S, T, _, nT, G = make_pairs(4, 512, seed=9)
    r_true = point_to_plane_terms(S, T, nT, G)[0].mean(1)
    r_inv = point_to_plane_terms(S, T, nT, torch.linalg.inv(G))[0].mean(1)
    assert (r_true < 0.6 * r_inv).all()


def test_torch_normals_are_unit_and_face_the_sensor():
    rng = np.random.default_rng(10)
    ground = np.c_[rng.uniform(-10, 10, (400, 2)), np.full(400, -1.7)].astype(np.float32)
    n = estimate_normals(torch.tensor(ground[None]), 12)[0].numpy()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(n[:, 2], 1.0, atol=1e-4)  # up, towards the sensor above the ground


# ---------------------------------------------------------------------------------------------
# inference API
# ---------------------------------------------------------------------------------------------
def _save(net: OdometryNet, path, pre: dict) -> None:
    path.mkdir(parents=True, exist_ok=True)
    torch.save({"model_state": net.state_dict(), "model_config": net.config(), "preprocess": pre, "global_epoch": 3},
               path / "model.pt")


def test_checkpoint_round_trip_and_predictions(tmp_path):
    net = small_net().eval()
    _save(net, tmp_path / "ck", {"n_points": 256})
    model, meta = load_checkpoint(tmp_path / "ck")
    model2, _ = load_checkpoint(tmp_path / "ck" / "model.pt")
    assert not model.training and meta["global_epoch"] == 3 and meta["preprocess"]["n_points"] == 256
    assert NetParams.from_dict(meta["model_config"]) == net.params
    S, T, nS, nT, _ = make_pairs(3, 256, seed=11)
    with torch.no_grad():
        ref = net(S, T, nS, nT)["T"].numpy()
    got = predict_pairs(model, S.numpy(), T.numpy(), nS.numpy(), nT.numpy())
    assert got.dtype == np.float64 and got.shape == (3, 4, 4)
    np.testing.assert_allclose(got, ref, atol=1e-9)
    np.testing.assert_allclose(predict_pair(model2, S[1].numpy(), T[1].numpy(), nS[1].numpy(), nT[1].numpy()), ref[1],
                               atol=1e-9)
    # Without normals the net estimates them itself; still a valid pose.
    T0 = predict_pairs(model, S.numpy(), T.numpy())
    np.testing.assert_allclose(np.linalg.det(T0[:, :3, :3]), 1.0, atol=1e-9)


def test_predict_sequence_integrates_consecutive_predictions(tmp_path):
    from activelo_dist.data.preprocess import PreprocessParams, ScanCache

    rng = np.random.default_rng(12)
    world = world_scene(12)
    poses = [np.eye(4)]
    for _ in range(4):
        poses.append(poses[-1] @ random_motion(rng))
    poses = np.stack(poses)
    root = tmp_path / "data"
    write_sequence_meta(root, "s0", poses)
    for f, P in enumerate(poses):
        write_scan(root, "s0", f, np.c_[scan_from(world, P, 3000, f), np.zeros(3000)].astype(np.float32))
    net = small_net().eval()
    pre = PreprocessParams(n_points=256, voxel_size_m=0.3).model_dump()
    _save(net, tmp_path / "ck", pre)
    model, meta = load_checkpoint(tmp_path / "ck")
    cache = ScanCache(tmp_path / "cache", PreprocessParams.from_dict(pre))
    T_world = predict_sequence(model, meta, root, "s0", cache, batch_size=3, init="identity")
    assert T_world.shape == (5, 4, 4)
    np.testing.assert_array_equal(T_world[0], np.eye(4))
    scans = [cache.get(root, "s0", f) for f in range(5)]
    assert all("dense_xyz" in s for s in scans)  # the dense target comes with every cached scan
    rel = predict_pairs(model, np.stack([s["xyz"] for s in scans[1:]]), np.stack([s["xyz"] for s in scans[:-1]]),
                        np.stack([s["normals"] for s in scans[1:]]), np.stack([s["normals"] for s in scans[:-1]]),
                        scans[:-1], None, np.stack([s["planarity"] for s in scans[1:]]))
    np.testing.assert_allclose(se3_inverse(T_world[:-1]) @ T_world[1:], rel, atol=1e-6)
    # Constant velocity (the default): pair k starts from pair k-1's prediction, one pair at a time.
    T_cv = predict_sequence(model, meta, root, "s0", cache)
    rel_cv = se3_inverse(T_cv[:-1]) @ T_cv[1:]
    for k in range(1, 4):
        expect = predict_pairs(model, scans[k + 1]["xyz"][None], scans[k]["xyz"][None], scans[k + 1]["normals"][None],
                               scans[k]["normals"][None], [scans[k]], rel_cv[k - 1][None], scans[k + 1]["planarity"][None])[0]
        np.testing.assert_allclose(rel_cv[k], expect, atol=1e-6)
    # No cache: preprocessed in memory with the checkpoint's parameters -> the same trajectory.
    np.testing.assert_allclose(predict_sequence(model, meta, root, "s0", None), T_cv, atol=1e-6)
    T_first = poses[0] @ make_se3(np.eye(3), [5.0, 0, 0])
    np.testing.assert_allclose(predict_sequence(model, meta, root, "s0", cache, T_world_first=T_first)[0], T_first)


def test_load_checkpoint_names_the_file_when_missing_or_wrong(tmp_path):
    from activelo_dist.errors import StorageError

    with pytest.raises(StorageError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "nope")
    torch.save({"weights": 1}, tmp_path / "bad.pt")
    with pytest.raises(StorageError, match="bad.pt: not an activelo checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")
