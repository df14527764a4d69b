"""AIS scoring: equivariance, snow sensitivity of SRL, and independence from the actor count."""

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch

from activelo_dist.config import load_config
from activelo_dist.core.se3 import se3_inverse
from activelo_dist.model.scoring import ScoreParams, score_pairs
from tests.helpers import box_scene_points, small_pose


def kabsch(src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """Rigid transform mapping src onto tgt (corresponding rows)."""
    cs, ct = src.mean(0), tgt.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (tgt - ct))
    D = np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, ct - R @ cs
    return T


def score_pair(predictor, src: dict, tgt: dict, sequence_id: str, pair_index: int, params: ScoreParams) -> dict:
    """One pair through the scorer's real path (``score_pairs``, the wrapper around ``ais.score_pairs``)."""
    return score_pairs(predictor, [(src, tgt, sequence_id, pair_index)], params)[0]


def kabsch_predictor(src, tgt, src_n, tgt_n, **_net_options):  # e.g. dense_iterations: no net here
    return np.stack([kabsch(s, t) for s, t in zip(src, tgt, strict=True)])


def _pair(T_i_j: np.ndarray, n: int = 600):
    """Frame j points and the same points seen from frame i (exact correspondences, same order)."""
    P_j = box_scene_points(n, seed=1)
    P_i = P_j @ T_i_j[:3, :3].T + T_i_j[:3, 3]
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    return {"xyz": P_j, "normals": normals}, {"xyz": P_i, "normals": normals @ T_i_j[:3, :3].T}


def test_pil_is_zero_for_an_equivariant_predictor():
    T_true = small_pose(0.8, 0.1, 0.02, 0.01, -0.01, 0.05)
    src, tgt = _pair(T_true)
    row = score_pair(kabsch_predictor, src, tgt, "seq", 0, ScoreParams(aug_scale=0.5, n_augmentations=6))
    assert row["pil"] < 1e-12
    assert row["pred_t_m"] == pytest.approx(np.linalg.norm(T_true[:3, 3]), abs=1e-9)


def test_pil_is_positive_for_a_predictor_that_ignores_the_input():
    T_true = small_pose(0.8, 0.1, 0.02, 0.01, -0.01, 0.05)
    src, tgt = _pair(T_true)

    def constant(src, tgt, src_n, tgt_n, **_net_options):
        return np.repeat(T_true[None], len(src), 0)

    row = score_pair(constant, src, tgt, "seq", 0, ScoreParams(aug_scale=0.5, n_augmentations=6))
    assert row["pil"] > 1e-4
    # and SRL is ~0 for the true pose on exact correspondences, large for a wrong pose
    assert row["srl"] < 1e-3

    def wrong(src, tgt, src_n, tgt_n, **_net_options):
        return np.repeat((T_true @ small_pose(1.0, 0.5, 0, 0, 0, 0.1))[None], len(src), 0)

    assert score_pair(wrong, src, tgt, "seq", 0, ScoreParams())["srl"] > 0.05


def test_pair_scores_are_seeded_per_pair():
    T_true = small_pose()
    src, tgt = _pair(T_true)

    def noisy(src, tgt, src_n, tgt_n, **_net_options):  # depends on the input only
        return np.stack([kabsch(s, t) @ small_pose(0.01 * s[0, 0], 0, 0, 0, 0, 0) for s, t in zip(src, tgt, strict=True)])

    a = score_pair(noisy, src, tgt, "seq", 3, ScoreParams(seed=1, round_idx=2))
    b = score_pair(noisy, src, tgt, "seq", 3, ScoreParams(seed=1, round_idx=2))
    c = score_pair(noisy, src, tgt, "seq", 4, ScoreParams(seed=1, round_idx=2))
    assert a == b and a["pil"] != c["pil"]


# ---- with the real net and the synthetic generator -------------------------------------------------
@pytest.fixture(scope="module")
def snow_pair_pool(tmp_path_factory):
    """The same sequence (scene, trajectory, traffic) generated clear and in heavy snow."""
    from activelo_dist.data.catalog import make_catalog, write_catalog
    from activelo_dist.data.synth.generate import generate_sequence
    from activelo_dist.data.synth.presets import QUICK16, WeatherSpec, build_preset

    root = tmp_path_factory.mktemp("snowpool")
    spec = next(s for s in build_preset("tiny", seed=0) if s.sequence_id == "clear000")
    spec = spec.model_copy(update={"sensor": QUICK16})  # the quickstart pool's 16-beam sensor
    clear = spec.model_copy(update={"sequence_id": "copy_clear"})
    snow = spec.model_copy(update={"sequence_id": "copy_snow", "domain": "snowy",
                                   "weather": WeatherSpec(kind="snow", snow_rate_mm_h=8.0)})
    rows = [generate_sequence(s, root, nthreads=1) for s in (clear, snow)]
    cat = write_catalog(make_catalog(rows), root / "catalog.parquet")
    return root, cat


@pytest.fixture(scope="module")
def net_checkpoint(tmp_path_factory, snow_pair_pool):
    """The net after a short unsupervised training on the clear copy (a model, not a random init)."""
    from activelo_dist.model.loss import loss_params
    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.model.pairs import PairLoader, training_pairs
    from activelo_dist.pipeline.train import make_optimizer, save_checkpoint, scan_cache, train_step

    root, cat = snow_pair_pool
    torch.manual_seed(0)
    torch.set_num_threads(1)
    cfg = _cfg(tmp_path_factory.mktemp("train_root"))
    model = build_model(cfg.model)
    opt = make_optimizer(model, 1e-3, (0.9, 0.99))
    rows = training_pairs(cat, ["copy_clear"])
    loader = PairLoader(scan_cache(cfg), model_params(cfg.model))
    for step in range(80):
        batch = loader.batch_from_rows([rows[(2 * step + k) % len(rows)] for k in range(2)])
        train_step(model, opt, batch, loss_params(cfg.train))
    d = tmp_path_factory.mktemp("ckpt")
    save_checkpoint(d, model, opt, model_params(cfg.model), {}, 1, [])
    return d


def _cfg(root: Path, n_actors: int = 1):
    return load_config(None, [f"storage.root={root}", f"ais.num_actors={n_actors}", "ais.n_augmentations=3",
                              "ais.batch_size=2", "preprocessing.n_points=512"])


def test_srl_ranks_heavy_snow_above_clear_copy(snow_pair_pool, net_checkpoint, tmp_path):
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.scoring import scorer_kwargs

    root, cat = snow_pair_pool
    cfg = _cfg(tmp_path)
    scorer = SequenceScorer(**scorer_kwargs(cfg, str(net_checkpoint), 0, 0))
    rows = read_catalog(cat).select(["root", "sequence_id"]).to_pydict()
    out = scorer({k: np.asarray(v) for k, v in rows.items()})
    srl = dict(zip(out["sequence_id"], out["srl"], strict=True))
    assert list(out["n_pairs"]) == [9, 9]
    assert srl["copy_snow"] > 1.1 * srl["copy_clear"], srl


def test_batched_scores_equal_one_pair_at_a_time(snow_pair_pool, net_checkpoint, tmp_path):
    """Pairs of both sequences share forward batches (7 pairs: chunks straddle the sequences);
    every pair's statistics equal, bit for bit, those of the pair scored alone."""
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.scoring import SequenceScorer, expand_pairs
    from activelo_dist.pipeline.scoring import scorer_kwargs

    root, cat = snow_pair_pool
    rows = read_catalog(cat).select(["root", "sequence_id"]).to_pydict()
    batch = {k: np.asarray(v) for k, v in rows.items()}
    out = {}
    for per_forward in (1, 7):
        kw = {**scorer_kwargs(_cfg(tmp_path), str(net_checkpoint), 0, 0), "pairs_per_forward": per_forward}
        scorer = SequenceScorer(**kw)
        pairs = [p for sid in batch["sequence_id"] for p in expand_pairs(str(root), str(sid))]
        out[per_forward] = (scorer.score_pair_rows({k: np.asarray([p[k] for p in pairs]) for k in pairs[0]}),
                            scorer(batch))
    (pairs1, seq1), (pairs7, seq7) = out[1], out[7]
    assert len(pairs1["srl"]) == 18
    for key in ("srl", "pil", "var_r", "var_t", "pred_t_m"):
        assert np.array_equal(pairs1[key], pairs7[key]), key
    for key in ("srl", "pil", "var_r", "var_t", "n_pairs"):
        assert np.array_equal(seq1[key], seq7[key]), key
    assert len(set(np.round(pairs1["pil"], 12))) > 9  # real, differing per-pair values


@pytest.mark.ray
def test_scores_identical_with_one_and_two_actors(ray_local, snow_pair_pool, net_checkpoint, tmp_path):
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.pipeline.scoring import SCORE_COLUMNS, score_sequences

    root, cat = snow_pair_pool
    catalog = read_catalog(cat)
    ids = catalog.column("sequence_id").to_pylist()
    t1 = score_sequences(_cfg(tmp_path, 1), str(net_checkpoint), catalog, ids, round_idx=1)
    t2 = score_sequences(_cfg(tmp_path, 2), str(net_checkpoint), catalog, ids, round_idx=1)
    assert t1.column_names == SCORE_COLUMNS
    assert t1.column("sequence_id").to_pylist() == sorted(ids)
    assert t1.column("n_pairs").to_pylist() == [9, 9]
    assert t1.equals(t2), (t1.to_pydict(), t2.to_pydict())
    assert np.all(np.isfinite(t1.column("combined").to_numpy()))
    # a different round draws different augmentations
    t3 = score_sequences(_cfg(tmp_path, 1), str(net_checkpoint), catalog, ids, round_idx=2)
    assert t3.column("pil").to_pylist() != t1.column("pil").to_pylist()
    assert isinstance(t1, pa.Table)


def test_unaugment_convention_matches_net_convention():
    """T_i_j' ΔT = T_i_j: an exact predictor of the augmented pair maps back to the truth."""
    from activelo_dist.core.ais import unaugment

    T = small_pose(0.5, 0.1, 0.0, 0.0, 0.0, 0.1)
    A = small_pose(0.1, -0.2, 0.05, 0.01, 0.02, -0.03)
    assert np.allclose(unaugment(T @ se3_inverse(A), A), T)


@pytest.mark.ray
def test_scoring_actor_killed_mid_job_scores_stay_complete(ray_local, snow_pair_pool, net_checkpoint, tmp_path):
    """An actor SIGKILLs itself when the second sequence arrives; Ray restarts it, retries the batch."""
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.pipeline.scoring import score_sequences

    root, cat = snow_pair_pool
    catalog = read_catalog(cat)
    ids = catalog.column("sequence_id").to_pylist()
    ref = score_sequences(_cfg(tmp_path / "ref", 1), str(net_checkpoint), catalog, ids, round_idx=1)
    cfg = _cfg(tmp_path / "faulty", 1)
    fault = cfg.root_path() / ".fault"
    fault.mkdir(parents=True)
    trigger = fault / "kill_scorer_at_copy_snow"
    trigger.write_text("")
    got = score_sequences(cfg, str(net_checkpoint), catalog, ids, round_idx=1)
    assert not trigger.exists(), "the fault was not injected"
    assert got.equals(ref), (got.to_pydict(), ref.to_pydict())


def test_normalised_pil_does_not_grow_with_speed():
    """A model that ignores its input (constant output) has raw PIL ∝ speed² (Σ ∝ the predicted
    motion); relative to the augmentations' own variance it is ~1 per term at every speed."""
    raw, norm = [], []
    for speed in (0.3, 1.0, 2.5):
        T_true = small_pose(speed, 0.1 * speed, 0.02, 0.01, -0.01, 0.05)
        src, tgt = _pair(T_true)

        def constant(src, tgt, src_n, tgt_n, T=T_true, **_net_options):
            return np.repeat(T[None], len(src), 0)

        raw.append(score_pair(constant, src, tgt, "seq", 0, ScoreParams(n_augmentations=32, pil_normalise="none"))["pil"])
        norm.append(score_pair(constant, src, tgt, "seq", 0, ScoreParams(n_augmentations=32))["pil"])
    assert raw[2] > 20 * raw[0]
    assert max(norm) < 3 * min(norm) and 0.5 < np.median(norm) < 4.0


def test_scores_with_per_scan_graphs_equal_those_the_net_builds(snow_pair_pool, net_checkpoint, tmp_path):
    """The scorer builds each scan's pyramid graphs once (``net.scan_graphs``) and feeds them to the
    original and the augmented passes; the scores equal, bit for bit, those of a scorer that lets the
    net build them for every pass (a rigid motion keeps every distance, hence the graph)."""
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.scoring import scorer_kwargs

    root, cat = snow_pair_pool
    batch = {k: np.asarray(v) for k, v in read_catalog(cat).select(["root", "sequence_id"]).to_pydict().items()}
    kw = scorer_kwargs(_cfg(tmp_path), str(net_checkpoint), 0, 0)
    with_graphs = SequenceScorer(**kw)
    assert with_graphs.net_params is not None
    built_by_net = SequenceScorer(**kw)
    built_by_net.net_params = None  # no "graphs" in the scans: the net builds them per pass
    a, b = with_graphs(batch), built_by_net(batch)
    for key in ("srl", "pil", "var_r", "var_t", "n_pairs"):
        assert np.array_equal(a[key], b[key]), key
    assert np.all(np.isfinite(a["pil"]))


def test_each_scan_is_preprocessed_once_and_only_sources_skip_the_dense_target(snow_pair_pool, net_checkpoint,
                                                                             tmp_path, monkeypatch):
    """A scan that is one pair's source and the next pair's target is computed once, whole; only a
    scan that is no pair's target (the last of a sequence) is computed without its dense target.
    The scores equal those of a scorer that computes every scan whole."""
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.data.preprocess import ScanCache
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.scoring import scorer_kwargs

    root, cat = snow_pair_pool
    batch = {k: np.asarray(v) for k, v in read_catalog(cat).select(["root", "sequence_id"]).to_pydict().items()}
    kw = {**scorer_kwargs(_cfg(tmp_path), str(net_checkpoint), 0, 0), "cache_root": None, "pairs_per_forward": 4}
    calls: list[tuple] = []
    real = ScanCache.compute

    def counting(self, root, sid, frame, dense=True):
        calls.append((sid, int(frame), dense))
        return real(self, root, sid, frame, dense)

    monkeypatch.setattr(ScanCache, "compute", counting)
    out = SequenceScorer(**kw)(batch)
    scans = [(sid, f) for sid, f, _ in calls]
    # 10 scans a sequence, 9 pairs; chunks of 4 pairs re-read a scan shared across a chunk boundary
    assert {sid for sid, _ in scans} == {"copy_clear", "copy_snow"}
    assert sorted((sid, f) for sid, f, d in calls if not d) == [("copy_clear", 9), ("copy_snow", 9)]
    assert len(scans) - len(set(scans)) == 2 * 2  # the two chunk boundaries of each sequence only
    whole = SequenceScorer(**kw)
    monkeypatch.setattr(ScanCache, "compute", lambda self, root, sid, frame, dense=True: real(self, root, sid, frame))
    ref = whole(batch)
    for key in ("srl", "pil", "var_r", "var_t", "n_pairs"):
        assert np.array_equal(out[key], ref[key]), key
