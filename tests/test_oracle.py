"""The oracle's ranking quantity: the true translation and rotation error of each predicted pair.

(That AIS scores, unlike the oracle, do not read the pool's pose files is tested with the
poseless pools, tests/test_poseless.py.)
"""

import numpy as np
import pytest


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


def _set_parameters(params, theta, step=None) -> None:
    """Put ``params`` back at ``theta`` and, given a flat ``step``, move them by it (under no_grad)."""
    import torch

    for p, p0 in zip(params, theta, strict=True):
        p.copy_(p0)
    if step is not None:
        k = 0
        for p in params:
            p += torch.from_numpy(step[k:k + p.numel()].reshape(p.shape)).to(p)
            k += p.numel()


def test_the_gain_predicts_what_a_step_on_a_sequence_does_to_the_val_error(tmp_path, tiny_pool):
    """``oracle_gain``'s first-order claim, checked by finite differences on a small net and the
    synthetic `tiny` pool (one of its sequences taken as the val split): a step of size eta down a
    sequence's training-loss gradient changes the val error by about ``-eta * oracle_gain_dot``; and
    the scorer's column is that inner product's cosine."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import torch

    from activelo_dist.config import LossParams, load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.model.oracle import (
        OracleScorer,
        gradient_gain,
        mean_gradient,
        supervised_error_rows,
        training_objective,
    )
    from activelo_dist.model.pairs import forward_batch, sequence_pairs
    from activelo_dist.pipeline.oracle import val_sequences
    from activelo_dist.pipeline.scoring import scorer_kwargs
    from activelo_dist.pipeline.train import make_optimizer, save_checkpoint

    torch.manual_seed(0)
    cfg = load_config(None, [f"storage.root={tmp_path / 'r'}", "preprocessing.n_points=256"])
    model = build_model(cfg.model)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_checkpoint(ckpt, model, make_optimizer(model, 1e-3, (0.9, 0.99)), model_params(cfg.model), {}, 1, [])
    cat = read_catalog(tiny_pool)
    split = ["val" if s == "clear001" else s_ for s, s_ in zip(cat.column("sequence_id").to_pylist(),
                                                               cat.column("split").to_pylist(), strict=True)]
    cat = cat.set_column(cat.schema.get_field_index("split"), "split", pa.array(split))
    val = val_sequences(cat)
    assert [s for _, s in val] == ["clear001"]
    loss = LossParams.of(cfg.train).model_dump()
    scorer = OracleScorer(**scorer_kwargs(cfg, str(ckpt), 1, 0), max_pairs=2, loss=loss, gain_val=val, gain_val_pairs=3,
                          gain_pairs=2)
    rows = cat.filter(pc.is_in(cat.column("sequence_id"), value_set=pa.array(["clear000", "snow000"])))
    out = scorer({k: np.asarray(v) for k, v in rows.select(["root", "sequence_id"]).to_pydict().items()})
    assert list(out["sequence_id"]) == ["clear000", "snow000"]
    assert np.all(np.isfinite(out["oracle_gain"])) and np.all(np.abs(out["oracle_gain"]) <= 1 + 1e-12)

    # both gradients are the gradients of what they claim, by finite differences on clear000 and the
    # val pairs: a step of eta down g changes its objective by about -eta |g|^2; the gain is then
    # their inner product (checked against the scorer's columns)
    net, loader = scorer._gain_model, scorer._loader
    root = rows.column("root")[0].as_py()
    val_rows = [r for rt, s in val for r in sequence_pairs(rt, s, 1, 3)]
    c_rows = sequence_pairs(root, "clear000", 1, 2)
    train_loss = training_objective(LossParams(**loss))
    g_c = mean_gradient(net, loader, c_rows, train_loss)
    g_v = mean_gradient(net, loader, val_rows, supervised_error_rows)
    cos, dot = gradient_gain(g_v, g_c)
    assert np.isclose(cos, out["oracle_gain"][0]) and np.isclose(dot, out["oracle_gain_dot"][0])
    params = [p for p in net.parameters() if p.requires_grad]
    theta = [p.detach().clone() for p in params]

    def objective(rows_, fn, step: np.ndarray | None = None) -> float:
        with torch.no_grad():
            _set_parameters(params, theta, step)
            net.train()
            b = loader.batch_from_rows(rows_)
            return float(fn(forward_batch(net, b), b).double())

    for rows_, fn, g in ((val_rows, supervised_error_rows, g_v), (c_rows, train_loss, g_c)):
        assert np.linalg.norm(g) > 0
        eta = 1e-3 / float(np.abs(g).max())  # no parameter moves by more than 1e-3
        measured = (objective(rows_, fn, -eta * g) - objective(rows_, fn)) / eta
        predicted = -float(g @ g)
        assert measured < 0 and abs(measured - predicted) < 0.3 * abs(predicted), (measured, predicted)


def test_the_log_objective_gain_descends_the_mean_log_error_per_val_sequence(tmp_path, tiny_pool):
    """``gain_objective="log_sequence"``: the val gradient is the gradient of ``mean_s log E_s`` (E_s: a
    val sequence's mean true pose error), checked by finite differences with two val sequences; it
    points elsewhere than the pooled one where the two errors differ; a name it does not know is refused."""
    import pyarrow as pa
    import torch

    from activelo_dist.config import LossParams, load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.model.oracle import OracleScorer, gradient_gain, supervised_error_rows
    from activelo_dist.model.pairs import forward_batch, sequence_pairs
    from activelo_dist.pipeline.oracle import val_sequences
    from activelo_dist.pipeline.scoring import scorer_kwargs
    from activelo_dist.pipeline.train import make_optimizer, save_checkpoint

    torch.manual_seed(0)
    cfg = load_config(None, [f"storage.root={tmp_path / 'r'}", "preprocessing.n_points=256"])
    model = build_model(cfg.model)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_checkpoint(ckpt, model, make_optimizer(model, 1e-3, (0.9, 0.99)), model_params(cfg.model), {}, 1, [])
    cat = read_catalog(tiny_pool)
    split = ["val" if s in ("clear001", "snow001") else s_ for s, s_ in zip(
        cat.column("sequence_id").to_pylist(), cat.column("split").to_pylist(), strict=True)]
    cat = cat.set_column(cat.schema.get_field_index("split"), "split", pa.array(split))
    val = val_sequences(cat)
    assert sorted(s for _, s in val) == ["clear001", "snow001"]
    kw = dict(**scorer_kwargs(cfg, str(ckpt), 1, 0), max_pairs=2, loss=LossParams.of(cfg.train).model_dump(),
              gain_val=val, gain_val_pairs=3, gain_pairs=2)
    with pytest.raises(ValueError, match="gain_objective 'median'"):
        OracleScorer(**kw, gain_objective="median")
    log_scorer = OracleScorer(**kw, gain_objective="log_sequence")
    g_log = log_scorer._val_gradient()
    g_pooled = OracleScorer(**kw)._val_gradient()
    net, loader = log_scorer._gain_model, log_scorer._loader
    per = [sequence_pairs(root, sid, 1, 3) for root, sid in val]
    params = [p for p in net.parameters() if p.requires_grad]
    theta = [p.detach().clone() for p in params]

    def errors(step: np.ndarray | None = None) -> list[float]:
        with torch.no_grad():
            _set_parameters(params, theta, step)
            net.train()
            out = []
            for rows in per:
                b = loader.batch_from_rows(rows)
                out.append(float(supervised_error_rows(forward_batch(net, b), b).double()))
            return out

    e0 = errors()
    assert min(e0) > 0 and max(e0) > 1.2 * min(e0), e0  # the two val sequences' errors differ
    eta = 1e-3 / float(np.abs(g_log).max())
    measured = (np.mean(np.log(errors(-eta * g_log))) - np.mean(np.log(e0))) / eta
    predicted = -float(g_log @ g_log)
    assert measured < 0 and abs(measured - predicted) < 0.3 * abs(predicted), (measured, predicted)
    errors()  # the parameters back where they were
    # not the pooled direction (that one would give a cosine of 1 to rounding, ~1e-12): each sequence
    # now weighs by 1 / E_s (an untrained net's per-sequence gradients are near parallel, so close to it)
    assert gradient_gain(g_log, g_pooled)[0] < 1 - 1e-6


@pytest.mark.ray
def test_the_scoring_job_writes_the_gain_against_the_val_split_and_refuses_a_catalog_without_one(
        tmp_path, tiny_pool, ray_local):
    """``pipeline/oracle.oracle_scores(gain=True)`` through the Ray Data actor pool: the same
    columns as the scorer called directly; without the gain, NaN; without a val split, an error
    that says so."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import torch

    from activelo_dist.config import LossParams, load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.errors import DataError
    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.model.oracle import OracleScorer
    from activelo_dist.pipeline.oracle import oracle_scores, val_sequences
    from activelo_dist.pipeline.scoring import scorer_kwargs
    from activelo_dist.pipeline.train import make_optimizer, save_checkpoint

    torch.manual_seed(0)
    cfg = load_config(None, [f"storage.root={tmp_path / 'r'}", "preprocessing.n_points=256",
                             "ais.max_pairs_per_sequence=2", "ais.num_actors=1"])
    model = build_model(cfg.model)
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_checkpoint(ckpt, model, make_optimizer(model, 1e-3, (0.9, 0.99)), model_params(cfg.model), {}, 1, [])
    cat = read_catalog(tiny_pool)
    ids = ["clear000", "snow000", "snow001"]
    with pytest.raises(DataError, match="no 'val' split"):
        oracle_scores(cfg, str(ckpt), cat, ids, 1, gain=True)
    split = ["val" if s == "clear001" else s_ for s, s_ in zip(cat.column("sequence_id").to_pylist(),
                                                               cat.column("split").to_pylist(), strict=True)]
    cat = cat.set_column(cat.schema.get_field_index("split"), "split", pa.array(split))
    table = oracle_scores(cfg, str(ckpt), cat, ids, 1, gain=True)
    assert table.column("sequence_id").to_pylist() == ids
    gain = np.asarray(table.column("oracle_gain").to_pylist())
    assert np.all(np.isfinite(gain)) and np.all(np.abs(gain) <= 1 + 1e-12)
    rows = cat.filter(pc.is_in(cat.column("sequence_id"), value_set=pa.array(ids)))
    direct = OracleScorer(**scorer_kwargs(cfg, str(ckpt), 1, 0), stride=cfg.ais.pair_stride, max_pairs=2,
                          loss=LossParams.of(cfg.train).model_dump(), gain_val=val_sequences(cat))(
        {k: np.asarray(v) for k, v in rows.select(["root", "sequence_id"]).to_pydict().items()})
    np.testing.assert_allclose(gain, direct["oracle_gain"], rtol=1e-6)
    plain = oracle_scores(cfg, str(ckpt), cat, ids, 1)
    assert np.all(np.isnan(np.asarray(plain.column("oracle_gain").to_pylist(), dtype=float)))
    np.testing.assert_allclose(plain.column("oracle_error").to_pylist(), table.column("oracle_error").to_pylist())
