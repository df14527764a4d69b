"""AIS scoring of frame pairs with a trained model: the net around ``core/ais.score_pairs`` (Eq. 11-16).

Eq. 11-16 themselves are ``ais.score_pairs``; this module is the wrapper around the net: batching
(``NetPredict`` stacks a batch of scan dicts into one forward pass), moving a scan
(``move_scan``), Eq. 11's residuals on the dense target (``target_residuals``), and caching
(``PairScorer``: the model once, each scan preprocessed once, its graphs and k-d tree once).
``PairScorer`` scores rows of frame pairs, ``pairs_per_forward`` pairs at a time: one forward batch
of the original pairs, one of their c augmentations each. The net's work is per pair (its own k-d tree, solves and stopping), and augmentations are seeded by
(seed, round, sequence, pair), so a pair's score does not depend on the batch it arrived in, on
the number of workers or on the order of batches (tested bit for bit).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np
import torch

from activelo_dist.config import ScoreParams
from activelo_dist.core import ais
from activelo_dist.core.ais import augment_points, pair_seed, rotate_vectors

logger = logging.getLogger(__name__)

# predictor(src_xyz [B,N,3], tgt_xyz [B,N,3], src_normals [B,N,3], tgt_normals [B,N,3]) -> T_tgt_src [B,4,4];
# called with ``tgt_dense=[target scan dict] * B`` as well when the target scan has a dense cloud.
Predictor = Callable[..., np.ndarray]


def point_to_plane_abs(src_xyz: np.ndarray, tgt_xyz: np.ndarray, tgt_normals: np.ndarray, T: np.ndarray,
                       tree=None) -> np.ndarray:
    """|n · (T q_src − NN(T q_src))| for every source point. ``[N]``. ``tree``: a k-d tree of
    ``tgt_xyz`` (as float32) already built (the target scan's, ``with_tree``); built here otherwise."""
    from activelo_dist.model.loss import TREE_MIN_POINTS, point_to_plane_terms

    with torch.no_grad():
        r = point_to_plane_terms(
            torch.as_tensor(src_xyz[None], dtype=torch.float32),
            torch.as_tensor(tgt_xyz[None], dtype=torch.float32),
            torch.as_tensor(tgt_normals[None], dtype=torch.float32),
            torch.as_tensor(T[None], dtype=torch.float32),
            None if tree is None or len(tgt_xyz) <= TREE_MIN_POINTS else [tree],  # as build_trees
        )[0]
    return np.abs(r.detach().cpu().numpy()[0].astype(np.float64))


def _uniform(items: list[tuple[dict, dict, str, int]]) -> bool:
    """The pairs can share one forward batch: same point counts, dense targets and planarity for all."""
    s0, t0 = items[0][0], items[0][1]
    shape = (np.shape(s0["xyz"]), np.shape(t0["xyz"]), "dense_xyz" in t0, "planarity" in s0)
    return all((np.shape(s["xyz"]), np.shape(t["xyz"]), "dense_xyz" in t, "planarity" in s) == shape for s, t, _, _ in items)


class NetPredict:
    """The net (a ``Predictor``) as ``ais.score_pairs``'s ``predict(src, tgt) -> T [B, 4, 4]`` over scan
    dicts: one forward batch of B uniform pairs (stacked clouds and normals; the target scans for the
    dense refinement where they carry a dense cloud; the sources' planarity and the scans' own kNN
    graphs where present, both invariant under the rigid augmentations). ``extra``: fixed keyword
    inputs of the net (``dense_iterations=0``: the augmented passes without dense refinement)."""

    def __init__(self, predictor: Predictor, **extra):
        self.predictor, self.extra = predictor, extra

    def __call__(self, srcs: Sequence[dict], tgts: Sequence[dict]) -> np.ndarray:
        src_xyz = np.stack([np.asarray(s["xyz"], np.float64) for s in srcs])  # [B, N, 3]
        src_n = np.stack([np.asarray(s["normals"], np.float64) for s in srcs])
        tgt_xyz = np.stack([np.asarray(t["xyz"], np.float64) for t in tgts])
        tgt_n = np.stack([np.asarray(t["normals"], np.float64) for t in tgts])
        kw: dict[str, object] = {"tgt_dense": list(tgts)} if "dense_xyz" in tgts[0] else {}
        if "planarity" in srcs[0]:
            kw["src_planarity"] = np.stack([np.asarray(s["planarity"]) for s in srcs])
        if all("graphs" in x for x in [*srcs, *tgts]):  # the scans' own graphs: built once per scan
            from activelo_dist.model.net import stack_graphs

            kw["src_graphs"] = stack_graphs([s["graphs"] for s in srcs])
            kw["tgt_graphs"] = stack_graphs([t["graphs"] for t in tgts])
        return self.predictor(src_xyz, tgt_xyz, src_n, tgt_n, **kw, **self.extra)


def move_scan(scan: dict, T_aug: np.ndarray) -> list[dict]:
    """The c copies of a source scan moved by ``T_aug [c, 4, 4]`` (points and normals; the planarity
    and kNN graphs it carries are invariant under a rigid motion and travel along)."""
    xyz = augment_points(np.asarray(scan["xyz"], np.float64), T_aug)  # [c, N, 3]
    normals = rotate_vectors(np.asarray(scan["normals"], np.float64), T_aug)
    keep = {k: scan[k] for k in ("planarity", "graphs") if k in scan}
    return [{"xyz": xyz[k], "normals": normals[k], **keep} for k in range(len(T_aug))]


def target_residuals(src: dict, tgt: dict, T: np.ndarray) -> np.ndarray:
    """Eq. 11's residuals of one pair: the source moved by ``T`` against the whole target cloud where
    there is one (a sample of it would add sub-sampling misses), else against its sample."""
    dense = "dense_xyz" in tgt
    ref_xyz = np.asarray(tgt["dense_xyz" if dense else "xyz"], np.float64)
    ref_n = np.asarray(tgt["dense_normals" if dense else "normals"], np.float64)
    return point_to_plane_abs(np.asarray(src["xyz"], np.float64), ref_xyz, ref_n, T, tgt.get("tree") if dense else None)


def predict_items(predictor: Predictor, items: list[tuple[dict, dict, str, int]]) -> np.ndarray:
    """The model's pose ``T_i_j [G, 4, 4]`` of each pair ``(src, tgt, sequence_id, pair_index)``
    (the original pass of ``score_pairs``, without augmentations)."""
    if not items:
        return np.zeros((0, 4, 4))
    if len(items) > 1 and not _uniform(items):
        return np.concatenate([predict_items(predictor, [it]) for it in items])
    T = NetPredict(predictor)([it[0] for it in items], [it[1] for it in items])
    return np.asarray(T, np.float64).reshape(len(items), 4, 4)


def score_pairs(
    predictor: Predictor,
    items: list[tuple[dict, dict, str, int]],
    params: ScoreParams,
) -> list[dict]:
    """SRL and PIL of several pairs ``(src, tgt, sequence_id, pair_index)`` (``ais.score_pairs``), in
    two forward batches: the pairs, then their c augmentations each.

    The net's computation is per pair (per-pair k-d trees, solves and dense-iteration stops) and the
    augmentations are seeded per pair, so a pair's score is the same in any batch (tested bit for bit
    against one pair at a time); the batch only shares the per-operation cost, which dominates at a
    few hundred points a scan (a pair alone ~5x the per-pair time of 16 together on one CPU thread).
    Pairs that cannot share a batch (point counts, dense targets or planarity differ) go one at a time.
    """
    if not items:
        return []
    if len(items) > 1 and not _uniform(items):
        return [row for it in items for row in score_pairs(predictor, [it], params)]
    stats = ais.score_pairs(
        NetPredict(predictor),
        target_residuals,
        [it[0] for it in items],
        [it[1] for it in items],
        [pair_seed(params.seed, params.round_idx, sid, k) for _, _, sid, k in items],
        params.aug_scale,
        int(params.n_augmentations),
        move=move_scan,
        predict_augmented=NetPredict(predictor) if params.pil_dense else NetPredict(predictor, dense_iterations=0),
        max_residual=params.srl_max_residual_m,
        normalise=params.pil_normalise == "augmentation",
    )
    return [{"sequence_id": sid, "pair_index": int(k), **row} for (_, _, sid, k), row in zip(items, stats, strict=True)]


def model_predictor(model, device: str = "cpu") -> Predictor:
    """Wrap the odometry net as a numpy predictor."""
    from activelo_dist.model.infer import predict_pairs

    def predict(src, tgt, src_n, tgt_n, tgt_dense=None, src_planarity=None, src_graphs=None, tgt_graphs=None,
                dense_iterations=None):
        return predict_pairs(model, src, tgt, src_n, tgt_n, tgt_dense, None, src_planarity, src_graphs, tgt_graphs,
                             dense_iterations)

    return predict


def expand_pairs(root: str, sequence_id: str, stride: int = 1, max_pairs: int = 0, point_columns: int = 4) -> list[dict]:
    """Pair rows of one sequence for scoring (no ground truth is read: the pool is unlabelled)."""
    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.model.pairs import scan_pairs

    pairs = scan_pairs(KittiSequence(root, sequence_id, point_columns), stride, max_pairs)
    return [
        {"root": str(root), "sequence_id": str(sequence_id), "frame_i": i, "frame_j": j, "pair_index": k}
        for k, (i, j) in enumerate(pairs)
    ]


def reduce_pairs(rows: dict[str, np.ndarray], sequence_id: str) -> dict:
    """Per-sequence means of the pair statistics, summed in pair order (deterministic)."""
    n = len(rows.get("pair_index", []))
    out: dict = {"sequence_id": sequence_id, "n_pairs": n}
    order = np.argsort(rows["pair_index"], kind="stable") if n else np.zeros(0, int)
    for key in ("srl", "pil", "var_r", "var_t"):
        vals = np.asarray(rows.get(key, []), dtype=np.float64)[order]
        finite = vals[np.isfinite(vals)]
        out[key] = float(np.sum(finite) / len(finite)) if len(finite) else float("nan")
    return out


class PairScorer:
    """Scores batches of pair rows (root, sequence_id, frame_i, frame_j, pair_index).

    Built once per worker: loads the checkpoint and the preprocessed-scan cache.
    """

    def __init__(
        self,
        checkpoint: str | None,
        cache_root: str | None,
        preprocess: dict,
        params: dict,
        torch_threads: int = 1,
        point_columns: int = 4,
        predictor: Predictor | None = None,
        pairs_per_forward: int = 16,
    ):
        from activelo_dist.data.preprocess import PreprocessParams, ScanCache

        torch.set_num_threads(max(1, int(torch_threads)))
        self.params = ScoreParams(**params)
        self.cache = ScanCache(cache_root, PreprocessParams.from_dict(preprocess), point_columns)
        self.point_columns = point_columns
        self.pairs_per_forward = pairs_per_forward  # pairs per forward batch (x (1 + c) for PIL)
        # the net's parameters where it is ours: each scan's pyramid graphs are then built once and
        # fed to the original and the c augmented passes (``net.scan_graphs``)
        self.net_params = None
        if predictor is None:
            from activelo_dist.model.infer import load_checkpoint

            if checkpoint is None:
                raise ValueError("PairScorer needs a checkpoint or a predictor; got neither")
            model, _ = load_checkpoint(checkpoint)
            predictor = model_predictor(model)
            self.net_params = model.params
        self.predictor = predictor

    def score_sequences(self, batch: dict[str, np.ndarray], stride: int = 1, max_pairs: int = 0) -> dict[str, np.ndarray]:
        """Catalog rows (root, sequence_id) -> one reduced row per sequence.

        The batch's sequences are expanded into frame pairs and scored ``pairs_per_forward`` at a
        time (tiny sequences share forward batches; a long one streams its scans a chunk at a time).
        """
        sids = [str(s) for s in batch["sequence_id"]]
        pairs = [p for k, sid in enumerate(sids)
                 for p in expand_pairs(str(batch["root"][k]), sid, stride, max_pairs, self.point_columns)]
        scored = self.score_pair_rows({key: np.asarray([p[key] for p in pairs]) for key in pairs[0]}) if pairs else {}
        owner = np.asarray([p["sequence_id"] for p in pairs])
        out: dict[str, list] = {}
        for sid in sids:
            mine = owner == sid
            row = reduce_pairs({key: np.asarray(v)[mine] for key, v in scored.items()}, sid)
            for key, v in row.items():
                out.setdefault(key, []).append(v)
        return {k: np.asarray(v) for k, v in out.items()}

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return self.score_pair_rows(batch)

    def _scan(self, memo: dict, root: str, sid: str, frame: int, tree: bool, dense: bool = True) -> dict:
        """A scan of this chunk: as a target (``tree``) with its dense cloud and k-d tree; as a source
        with its sample only when ``dense`` is false (``ScanCache.get(dense=False)``: no dense normals
        to compute or store), which ``score_pair_rows`` asks only for a scan that is no pair's target."""
        from activelo_dist.model.infer import with_tree

        key = (root, sid, frame)
        if key not in memo:
            memo[key] = self.cache.get(root, sid, frame, dense=dense)
            if self.net_params is not None:
                from activelo_dist.model.net import scan_graphs

                memo[key] = {**memo[key], "graphs": scan_graphs(memo[key]["xyz"], self.net_params)}
        if tree:
            memo[key] = with_tree(memo[key])
        return memo[key]

    def _chunks(self, batch: dict[str, np.ndarray]):
        """The batch's pairs as ``items`` for ``score_pairs``, ``pairs_per_forward`` at a time."""
        n = len(batch["sequence_id"])
        step = max(1, int(self.pairs_per_forward))
        targets = {(str(r), str(s), int(f)) for r, s, f in zip(batch["root"], batch["sequence_id"], batch["frame_i"], strict=True)}
        for s0 in range(0, n, step):
            scans: dict[tuple, dict] = {}  # this chunk's scans (consecutive pairs share one)
            items = []
            for k in range(s0, min(n, s0 + step)):
                root, sid = str(batch["root"][k]), str(batch["sequence_id"][k])
                tgt = self._scan(scans, root, sid, int(batch["frame_i"][k]), tree=True)
                j = int(batch["frame_j"][k])
                src = self._scan(scans, root, sid, j, tree=False, dense=(root, sid, j) in targets)
                items.append((src, tgt, sid, int(batch["pair_index"][k])))
            yield items

    def predict_pair_rows(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """Pair rows -> the model's pose ``T_i_j [n, 4, 4]`` of each (no augmentations)."""
        out = [predict_items(self.predictor, items) for items in self._chunks(batch)]
        return np.concatenate(out) if out else np.zeros((0, 4, 4))

    def score_pair_rows(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Pair rows (root, sequence_id, frame_i, frame_j, pair_index) -> one score row per pair.

        A scan that is some pair's target in the batch is read whole even where it is a source, so
        each scan is preprocessed once; one that is only ever a source (the last of a sequence, or
        every source with ``ais.max_pairs_per_sequence=1``) is read without its dense target."""
        out: dict[str, list] = {}
        for items in self._chunks(batch):
            for row in score_pairs(self.predictor, items, self.params):
                for key, v in row.items():
                    out.setdefault(key, []).append(v)
        return {k: np.asarray(v) for k, v in out.items()}


class SequenceScorer(PairScorer):
    """The callable class of the Ray Data scoring job: catalog rows in, per-sequence scores out.

    ``fault_dir``: fault-injection hook for the fault-tolerance tests. If the file
    ``<fault_dir>/kill_scorer_at_<sequence_id>`` exists when that sequence arrives, the actor
    removes it and kills its own process (SIGKILL), once.
    """

    def __init__(self, *args, stride: int = 1, max_pairs: int = 0, fault_dir: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.stride, self.max_pairs = stride, max_pairs
        self.fault_dir = fault_dir

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.fault_dir:
            _maybe_die(self.fault_dir, [str(s) for s in batch["sequence_id"]])
        return self.score_sequences(batch, self.stride, self.max_pairs)


def _maybe_die(fault_dir: str, sequence_ids: list[str]) -> None:
    import os
    import signal
    from pathlib import Path

    for sid in sequence_ids:
        trigger = Path(fault_dir) / f"kill_scorer_at_{sid}"
        try:
            trigger.unlink()
        except FileNotFoundError:
            continue
        logger.warning("fault injection: scoring actor %d dies at sequence %s", os.getpid(), sid)
        os.kill(os.getpid(), signal.SIGKILL)
