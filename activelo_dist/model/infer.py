"""Inference API used by evaluation, the baselines and the AIS scorer.

- ``load_checkpoint(path) -> (model, meta)``: a checkpoint directory (or its ``model.pt``), on CPU, eval mode.
- ``predict_pair(model, src, tgt)`` / ``predict_pairs(model, src[B,N,3], tgt[B,N,3])``: ``T_tgt_src``
  (src = later frame j, tgt = earlier frame i), numpy float64.
- ``predict_sequence(model, meta, root, sequence_id, cache)``: ``T_world_lidar`` of the scans present,
  integrated from consecutive predictions (``T_world_j = T_world_i @ T_i_j``).
- ``predict_sequences(model, meta, [(root, sequence_id), ...], cache)``: the same for several
  sequences run in lockstep (pair k of every sequence in one forward batch); each result equals
  ``predict_sequence``'s.
- ``write_kitti_poses(path, T_world_lidar, Tr)``: the KITTI pose file in the ground truth's
  camera-0 convention (re-exported from ``data.kitti``; the devkit and evo read it).
"""

from __future__ import annotations

import logging
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from activelo_dist.core.se3 import integrate_relative
from activelo_dist.data.kitti import KittiSequence, write_kitti_poses  # noqa: F401  (re-export)
from activelo_dist.data.outputs import temp_path
from activelo_dist.data.preprocess import PreprocessParams, ScanCache
from activelo_dist.errors import DataError, StorageError
from activelo_dist.model.net import OdometryNet
from activelo_dist.model.pairs import dense_batch, with_tree  # noqa: F401  (with_tree re-exported)

logger = logging.getLogger(__name__)

CHECKPOINT_FILE = "model.pt"


def checkpoint_file(path: str | Path) -> Path:
    p = Path(path)
    return p / CHECKPOINT_FILE if p.is_dir() else p


def plain_metadata(obj):
    """``obj`` with numpy scalars/arrays turned into Python numbers/lists, so that a checkpoint holds
    only tensors and plain containers and loads with ``torch.load(weights_only=True)``."""
    if isinstance(obj, np.generic):  # before the float check: np.float64 is a float
        return obj.item()
    if isinstance(obj, torch.Tensor) or obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, dict):
        return {plain_metadata(k): plain_metadata(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(plain_metadata(v) for v in obj)
    return obj


def _unpickling_reason(exc: Exception) -> str:
    """The one informative line of torch's multi-line weights_only refusal."""
    lines = [" ".join(ln.split()) for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if "global" in ln.lower() or "unsupported" in ln.lower():
            return ln.removeprefix("WeightsUnpickler error: ")
    return lines[-1] if lines else type(exc).__name__


def read_checkpoint(path: str | Path) -> dict:
    """The raw checkpoint dict (``model_state``, ``model_config``, ``preprocess``, ``optimizer_state``, ``global_epoch``, …).

    Loaded with ``weights_only=True``: tensors and plain metadata only. A file that would need any
    other Python object (a pickled callable can run code) is refused with one line; nothing of it runs.
    """
    f = checkpoint_file(path)
    if not f.is_file():
        raise StorageError(f"{f}: checkpoint not found (expected a directory with {CHECKPOINT_FILE} or the file itself)")
    try:
        ckpt = torch.load(f, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise StorageError(f"{f}: refused: not a plain activelo checkpoint (holds Python objects other than tensors "
                           f"and plain metadata; loading it could run code): {_unpickling_reason(exc)}") from None
    except OSError as exc:
        raise StorageError(f"{f}: cannot read checkpoint ({exc.strerror or exc})") from None
    except Exception as exc:  # torch raises many types for a corrupt file
        raise StorageError(f"{f}: cannot read checkpoint ({type(exc).__name__}: {' '.join(str(exc).split())[:200]})") from None
    if not isinstance(ckpt, dict):
        raise StorageError(f"{f}: not an activelo checkpoint (holds a {type(ckpt).__name__}, expected a dict)")
    for key in ("model_state", "model_config"):
        if key not in ckpt:
            raise StorageError(f"{f}: not an activelo checkpoint (no '{key}'; keys {sorted(ckpt)[:8]})")
    return ckpt


def export_checkpoint(path: str | Path, out: str | Path, extra: dict | None = None) -> Path:
    """Write a small, shippable copy of a training checkpoint: weights, model config, preprocessing,
    global epoch and history only (no optimizer state), plus ``extra`` plain metadata (how it was
    trained). Written to a temporary name and renamed."""
    ckpt = read_checkpoint(path)
    keep = plain_metadata({k: ckpt[k] for k in ("model_config", "preprocess", "global_epoch", "history") if k in ckpt})
    keep["model_state"] = {k: v.detach().clone().contiguous() for k, v in ckpt["model_state"].items()}
    if extra:
        keep["about"] = plain_metadata(dict(extra))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(out)
    torch.save(keep, tmp)
    tmp.replace(out)
    return out


def verify_checkpoint(path: str | Path) -> dict:
    """Check a checkpoint once, before any work: it loads (``read_checkpoint``), its model config
    builds a net, its weights fit that net (names and shapes), and a forward pass on a tiny input
    gives finite poses. StorageError naming the file and what was wrong; the checkpoint dict if fine."""
    ckpt = read_checkpoint(path)
    f = checkpoint_file(path)
    cfg = ckpt["model_config"]
    if not isinstance(cfg, dict):
        raise StorageError(f"{f}: model_config is a {type(cfg).__name__}, expected a mapping of net settings")
    try:
        model = OdometryNet(**cfg)
    except Exception as exc:  # noqa: BLE001  unknown keys, wrong kinds, impossible sizes
        raise StorageError(f"{f}: model_config does not build a net ({type(exc).__name__}: "
                           f"{' '.join(str(exc).split())[:200]})") from None
    state = ckpt["model_state"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise StorageError(f"{f}: model_state is not a mapping of tensors")
    own = model.state_dict()
    missing, extra = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    if missing or extra:
        raise StorageError(f"{f}: weights do not fit the net of its model_config (missing {missing[:3]}, "
                           f"unexpected {extra[:3]})")
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise StorageError(f"{f}: weight {k} has shape {tuple(state[k].shape)}, the net of its model_config "
                               f"needs {tuple(v.shape)}")
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if bad:
        raise StorageError(f"{f}: weight {bad[0]} holds NaN/inf values ({len(bad)} such tensor(s))")
    model.load_state_dict(state)
    model.eval()
    n = int((ckpt.get("preprocess") or {}).get("n_points", 512) or 512)
    rng = np.random.default_rng(0)
    src = rng.normal(0.0, 10.0, (1, n, 3)).astype(np.float32)
    try:
        T = predict_pairs(model, src, src + np.float32(0.1))
    except Exception as exc:  # noqa: BLE001  a net that cannot run on an input of its own size
        raise StorageError(f"{f}: forward pass on a test input failed ({type(exc).__name__}: "
                           f"{' '.join(str(exc).split())[:200]})") from None
    if not np.isfinite(T).all():
        raise StorageError(f"{f}: forward pass on a test input gives non-finite poses")
    return ckpt


def load_checkpoint(path: str | Path) -> tuple[OdometryNet, dict]:
    """``(model in eval mode on CPU, meta)``; meta holds everything but the weights and optimizer."""
    ckpt = read_checkpoint(path)
    model = OdometryNet(**ckpt["model_config"])
    model.load_state_dict(ckpt["model_state"])
    model.eval()
    meta = {k: v for k, v in ckpt.items() if k not in ("model_state", "optimizer_state")}
    meta["path"] = str(checkpoint_file(path))
    meta.setdefault("preprocess", {})
    return model, meta


def _device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device


@torch.no_grad()
def predict_pairs(
    model: OdometryNet,
    src_batch: np.ndarray,
    tgt_batch: np.ndarray,
    src_normals: np.ndarray | None = None,
    tgt_normals: np.ndarray | None = None,
    tgt_dense: list[dict] | None = None,
    T_init: np.ndarray | None = None,
    src_planarity: np.ndarray | None = None,
    src_graphs: dict | None = None,
    tgt_graphs: dict | None = None,
    dense_iterations: int | None = None,
) -> np.ndarray:
    """``T_tgt_src [B, 4, 4] float64`` for ``src_batch, tgt_batch [B, N, 3]`` (normals optional: PCA inside).

    ``tgt_dense``: per pair the prepared target scan (``dense_xyz``, ``dense_normals``, optionally its
    k-d ``tree``, ``dense_planarity``) to refine against; ``T_init [B, 4, 4]``: starting poses (default
    identity); ``src_planarity [B, N]``: the source points' planarity from preprocessing;
    ``src_graphs``/``tgt_graphs``: the clouds' pyramid graphs (``net.scan_graphs`` stacked by
    ``net.stack_graphs``), computed by the net when absent; ``dense_iterations``: at most this many
    dense refinement iterations (None: the net's own count).
    """
    dev = _device(model)

    def t(x):
        return None if x is None else torch.as_tensor(np.asarray(x, dtype=np.float32), device=dev)

    dense = dense_batch(tgt_dense, dev) if tgt_dense else {}
    T0 = None if T_init is None else torch.as_tensor(np.asarray(T_init, dtype=np.float64), device=dev)
    was_training = model.training
    model.eval()
    out = model(t(src_batch), t(tgt_batch), t(src_normals), t(tgt_normals),
                tgt_dense_xyz=dense.get("tgt_dense_xyz"), tgt_dense_normals=dense.get("tgt_dense_normals"),
                tgt_trees=dense.get("tgt_trees"), T_init=T0, src_planarity=t(src_planarity),
                tgt_dense_planarity=dense.get("tgt_dense_planarity"), src_graphs=src_graphs, tgt_graphs=tgt_graphs,
                prune_far=True, dense_iterations=dense_iterations)  # the pose only is kept: the same T, fewer search steps
    model.train(was_training)
    return out["T"].double().cpu().numpy()


def predict_pair(model: OdometryNet, src: np.ndarray, tgt: np.ndarray, src_normals=None, tgt_normals=None,
                 tgt_dense: dict | None = None, T_init: np.ndarray | None = None,
                 src_planarity: np.ndarray | None = None) -> np.ndarray:
    """``T_tgt_src (4, 4)`` of one pair ``src, tgt [N, 3]``."""
    return predict_pairs(
        model,
        np.asarray(src)[None, :, :3],
        np.asarray(tgt)[None, :, :3],
        None if src_normals is None else np.asarray(src_normals)[None],
        None if tgt_normals is None else np.asarray(tgt_normals)[None],
        None if tgt_dense is None else [tgt_dense],
        None if T_init is None else np.asarray(T_init)[None],
        None if src_planarity is None else np.asarray(src_planarity)[None],
    )[0]


def predict_scans(model: OdometryNet, srcs: list[dict], tgts: list[dict], T_init: np.ndarray | None = None) -> np.ndarray:
    """``predict_pairs`` of prepared scans (``ScanCache`` dicts, targets ``with_tree``): ``srcs[b]``
    onto ``tgts[b]``; the dense targets and the planarity are used where every scan has them."""
    return predict_pairs(
        model,
        np.stack([c["xyz"] for c in srcs]),
        np.stack([c["xyz"] for c in tgts]),
        np.stack([c["normals"] for c in srcs]),
        np.stack([c["normals"] for c in tgts]),
        tgts if all("dense_xyz" in c for c in tgts) else None,
        T_init,
        np.stack([c["planarity"] for c in srcs]) if all("planarity" in c for c in srcs) else None,
    )


INIT_MODES = ("constant_velocity", "identity")


def predict_sequence(
    model: OdometryNet,
    meta: dict,
    root: str | Path,
    sequence_id: str,
    cache: ScanCache | None = None,
    batch_size: int = 8,
    point_columns: int = 4,
    T_world_first: np.ndarray | None = None,
    init: str = "constant_velocity",
) -> np.ndarray:
    """``T_world_lidar [n_scans, 4, 4]`` of the scans present (in ``scan_frames`` order).

    Consecutive present scans form the pairs; the first pose is the identity or ``T_world_first``.
    ``init="constant_velocity"`` starts every pair from the previous pair's predicted motion (as
    the classical baselines do; pairs then run one after another), ``"identity"`` from the identity
    (pairs batched ``batch_size`` at a time). Without a cache the scans are preprocessed in memory
    with the checkpoint's parameters.
    """
    if init not in INIT_MODES:
        raise DataError(f"predict_sequence: init must be one of {INIT_MODES}, got {init!r}")
    seq = KittiSequence(root, sequence_id, point_columns)
    frames = [int(f) for f in seq.scan_frames]
    if not frames:
        raise DataError(f"{seq.velodyne_dir}: no scans for sequence {sequence_id}")
    if cache is None:
        cache = ScanCache(None, PreprocessParams.from_dict(meta.get("preprocess", {})), point_columns)
    elif meta.get("preprocess") and cache.params != PreprocessParams.from_dict(meta["preprocess"]):
        logger.warning("sequence %s: cache parameters differ from the checkpoint's preprocessing", sequence_id)
    rel = []
    prev = with_tree(cache.get(root, sequence_id, frames[0]))
    step = 1 if init == "constant_velocity" else max(1, int(batch_size))
    T_last: np.ndarray | None = None  # last relative pose of the previous chunk [4, 4]
    for s in range(1, len(frames), step):
        chunk = [with_tree(cache.get(root, sequence_id, f)) for f in frames[s : s + step]]
        tgts = [prev] + chunk[:-1]
        T_init: np.ndarray | None = None if T_last is None or init == "identity" else T_last[None]
        T = predict_scans(model, chunk, tgts, T_init)
        rel.append(T)
        T_last = T[-1]
        prev = chunk[-1]
    T_rel = np.concatenate(rel) if rel else np.zeros((0, 4, 4))
    return integrate_relative(T_rel, T_world_first)


def predict_sequences(
    model: OdometryNet,
    meta: dict,
    sequences: list[tuple[str, str]],
    cache: ScanCache | None = None,
    batch_size: int = 8,
    point_columns: int = 4,
    init: str = "constant_velocity",
) -> list[np.ndarray]:
    """``predict_sequence`` of each ``(root, sequence_id)``, the sequences run in lockstep.

    With ``init="constant_velocity"`` a sequence's pairs must run one after another (each starts
    from the previous pair's motion), so one sequence alone is a forward batch of 1, where the
    per-operation cost dominates. Here step k predicts pair k of every sequence that has one in
    one batch. The net's work is per pair (its own k-d tree, solve and stopping test), so every
    pose equals, bit for bit, the one-sequence result (tested); the batch only shares the
    per-operation cost. ``init="identity"`` batches within each sequence already and runs them
    one by one.
    """
    if init not in INIT_MODES:
        raise DataError(f"predict_sequences: init must be one of {INIT_MODES}, got {init!r}")
    if cache is None:
        cache = ScanCache(None, PreprocessParams.from_dict(meta.get("preprocess", {})), point_columns)
    if init == "identity" or len(sequences) <= 1:
        return [predict_sequence(model, meta, root, sid, cache, batch_size, point_columns, init=init)
                for root, sid in sequences]
    states = []
    for root, sid in sequences:
        seq = KittiSequence(root, sid, point_columns)
        frames = [int(f) for f in seq.scan_frames]
        if not frames:
            raise DataError(f"{seq.velodyne_dir}: no scans for sequence {sid}")
        states.append(_Lockstep(str(root), str(sid), frames, with_tree(cache.get(root, sid, frames[0]))))
    eye = np.eye(4)
    for k in range(1, max(len(st.frames) for st in states)):
        active = [st for st in states if k < len(st.frames)]
        srcs = [with_tree(cache.get(st.root, st.sid, st.frames[k])) for st in active]
        # one forward batch per input layout (uniform preprocessing: one batch)
        groups: dict[tuple, list[int]] = {}
        for i, (st, src) in enumerate(zip(active, srcs, strict=True)):
            key = ("dense_xyz" in st.prev, "planarity" in src, np.shape(src["xyz"]), np.shape(st.prev["xyz"]))
            groups.setdefault(key, []).append(i)
        for idx in groups.values():
            T = predict_scans(model, [srcs[i] for i in idx], [active[i].prev for i in idx],
                              np.stack([_or_eye(active[i].T_last, eye) for i in idx]))
            for i, T_k in zip(idx, T, strict=True):
                active[i].rel.append(T_k)
                active[i].T_last = T_k
        for st, src in zip(active, srcs, strict=True):
            st.prev = src
    return [integrate_relative(np.stack(st.rel) if st.rel else np.zeros((0, 4, 4)), None) for st in states]


def _or_eye(T: np.ndarray | None, eye: np.ndarray) -> np.ndarray:
    return eye if T is None else T


@dataclass
class _Lockstep:
    """One sequence's progress in ``predict_sequences``."""

    root: str
    sid: str
    frames: list[int]
    prev: dict  # the previous prepared scan (the next pair's target)
    rel: list[np.ndarray] = field(default_factory=list)
    T_last: np.ndarray | None = None
