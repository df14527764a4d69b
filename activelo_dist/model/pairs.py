"""Training pairs of frames and the batch loader that turns them into tensors.

A pair row (the unit Ray Data moves around) is plain data::

    {"root": str, "sequence_id": str, "frame_src": j, "frame_tgt": i, "T_gt": [16 floats]}

with ``j`` the later frame (``i + 1``), ``i`` the earlier one and ``T_gt`` the ground-truth
``T_i_j = inv(T_world_i) @ T_world_j`` (row-major 4x4; NaN when the sequence has no poses). The
loss never uses ``T_gt`` unless ``train.supervised_weight > 0``; it is logged as a pose error.

``PairLoader`` reads preprocessed scans through ``ScanCache``, adds the net's pyramid graphs
(``net.pyramid_graphs``) and keeps both in an LRU memory cache across epochs, so from the second
epoch on a batch costs only a dictionary lookup and a stack.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from activelo_dist.core.se3 import se3_inverse
from activelo_dist.data.catalog import read_catalog
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.data.preprocess import ScanCache
from activelo_dist.errors import DataError
from activelo_dist.model.net import NetParams, collate_graphs, pyramid_graphs

logger = logging.getLogger(__name__)

PAIR_COLUMNS = ("root", "sequence_id", "frame_src", "frame_tgt", "T_gt")


def scan_pairs(seq: KittiSequence, stride: int = 1, max_pairs: int = 0) -> list[tuple[int, int]]:
    """Consecutive frame pairs ``(i, i+1)`` whose two scans exist, every ``stride``-th, at most
    ``max_pairs`` evenly spaced over the sequence (0 = all). Reads no pose."""
    pairs = seq.consecutive_scan_pairs(1)[:: max(1, int(stride))]
    if max_pairs and len(pairs) > max_pairs:
        keep = np.unique(np.linspace(0, len(pairs) - 1, int(max_pairs)).round().astype(int))
        pairs = [pairs[k] for k in keep]
    return pairs


def sequence_pairs(
    root: str, sequence_id: str, stride: int = 1, max_pairs: int = 0, point_columns: int = 4
) -> list[dict]:
    """Consecutive frame pairs ``(i, i+1)`` whose two scans exist, every ``stride``-th, at most
    ``max_pairs`` (evenly spaced; 0 = all)."""
    seq = KittiSequence(root, sequence_id, point_columns)
    pairs = scan_pairs(seq, stride, max_pairs)
    try:
        poses = seq.poses  # [N, 4, 4] T_world_lidar
    except DataError as exc:
        logger.warning("sequence %s: no ground-truth poses (%s); pose errors will not be logged", sequence_id, exc)
        poses = None
    rows = []
    for i, j in pairs:
        if poses is not None and j < len(poses):
            T = (se3_inverse(poses[i]) @ poses[j]).reshape(-1)  # T_i_j
        else:
            T = np.full(16, np.nan)
        rows.append({"root": str(root), "sequence_id": str(sequence_id), "frame_src": int(j), "frame_tgt": int(i), "T_gt": T.tolist()})
    return rows


def catalog_rows(catalog: str | pa.Table, sequence_ids: list[str] | None) -> list[dict]:
    """Catalog rows (dicts) of ``sequence_ids`` in the given order (all rows when ``None``)."""
    table = read_catalog(catalog) if not isinstance(catalog, pa.Table) else catalog
    rows = table.select(["sequence_id", "root"]).to_pylist()
    if sequence_ids is None:
        return rows
    by_id = {r["sequence_id"]: r for r in rows}
    missing = [s for s in sequence_ids if s not in by_id]
    if missing:
        src = catalog if not isinstance(catalog, pa.Table) else "catalog"
        raise DataError(f"{src}: sequence ids {missing[:10]} not in the catalog ({len(rows)} sequences)")
    return [by_id[s] for s in sequence_ids]


def training_pairs(
    catalog: str | pa.Table, sequence_ids: list[str] | None, stride: int = 1, max_pairs: int = 0, point_columns: int = 4
) -> list[dict]:
    """All pair rows of the selected sequences (driver side; O(selected pairs) small dicts)."""
    out: list[dict] = []
    for r in catalog_rows(catalog, sequence_ids):
        out.extend(sequence_pairs(r["root"], r["sequence_id"], stride, max_pairs, point_columns))
    return out


def forward_batch(model, batch: dict, T_init=None) -> dict:
    """The net on a ``PairLoader`` batch (training, and the oracle's gradients in ``model/oracle.py``)."""
    return model(
        batch["src_xyz"], batch["tgt_xyz"], batch["src_normals"], batch["tgt_normals"], batch["src_graphs"], batch["tgt_graphs"],
        batch.get("tgt_dense_xyz"), batch.get("tgt_dense_normals"), batch.get("tgt_trees"), T_init,
        batch.get("src_planarity"), batch.get("tgt_dense_planarity"),
    )


def with_tree(scan: dict) -> dict:
    """The prepared scan with a k-d tree of its dense cloud (built once, reused by every query)."""
    if "dense_xyz" in scan and "tree" not in scan:
        from scipy.spatial import cKDTree

        scan = {**scan, "tree": cKDTree(scan["dense_xyz"])}
    return scan


def strided(a: np.ndarray, n: int) -> np.ndarray:
    """``n`` rows of ``a`` evenly spaced over it (rows repeat where ``a`` has fewer than ``n``)."""
    return a[np.linspace(0, len(a) - 1, int(n)).round().astype(np.int64)]


def pad_stack(arrays: list[np.ndarray]) -> np.ndarray:
    """Stack ``[M_b, C]`` arrays of different lengths into ``[B, max M, C]``, padding each by repeating
    its own first rows (harmless for nearest-neighbour search: a repeated point is the same point)."""
    m = max(len(a) for a in arrays)
    return np.stack([a if len(a) == m else np.concatenate([a, np.resize(a, (m - len(a), a.shape[1]))]) for a in arrays])


def dense_batch(tgt: list[dict], device=None) -> dict:
    """``tgt_dense_xyz/normals [B, M, 3]`` and ``tgt_trees`` of prepared target scans (empty without dense)."""
    if not tgt or any("dense_xyz" not in x for x in tgt):
        return {}
    out: dict[str, Any] = {
        "tgt_dense_xyz": torch.from_numpy(pad_stack([x["dense_xyz"] for x in tgt])).to(device),
        "tgt_dense_normals": torch.from_numpy(pad_stack([x["dense_normals"] for x in tgt])).to(device),
    }
    if all("dense_planarity" in x for x in tgt):
        out["tgt_dense_planarity"] = torch.from_numpy(pad_stack([x["dense_planarity"][:, None] for x in tgt])[..., 0]).to(device)
    if device is None or torch.device(device).type == "cpu":
        out["tgt_trees"] = [x["tree"] for x in tgt] if all("tree" in x for x in tgt) else None
    return out


class PairLoader:
    """Rows of pairs -> a batch of tensors for the net; an LRU memory cache of prepared scans."""

    def __init__(self, cache: ScanCache, net_params: NetParams, memory_mb: float = 1024, loss_points: int = 0):
        self.cache = cache
        self.net_params = net_params
        # > 0: batches carry ``src_loss_xyz [B, loss_points, 3]``, evenly strided points of each
        # source's whole (dense) scan, for the training loss (LossParams.loss_source_points)
        self.loss_points = int(loss_points)
        self.memory_bytes = int(memory_mb * 2**20)
        self._mem: OrderedDict = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    def scan(self, root: str, sequence_id: str, frame: int) -> dict:
        key = (str(root), str(sequence_id), int(frame))
        item = self._mem.get(key)
        if item is not None:
            self._mem.move_to_end(key)
            self.hits += 1
            return item
        self.misses += 1
        s = self.cache.get(root, sequence_id, frame)
        item = {"xyz": s["xyz"], "normals": s["normals"], "graphs": pyramid_graphs(s["xyz"], self.net_params)}
        if "planarity" in s:
            item["planarity"] = s["planarity"]
        size = s["xyz"].nbytes * 2 + sum(a.nbytes for v in item["graphs"].values() for a in v)
        if "dense_xyz" in s:  # the dense target and its k-d tree (built once per scan)
            item.update({k: v for k, v in with_tree(s).items() if k.startswith("dense_") or k == "tree"})
            size += s["dense_xyz"].nbytes * 4
        if size <= self.memory_bytes:
            self._mem[key] = item
            self._bytes += size
            item["_bytes"] = size
            while self._bytes > self.memory_bytes and self._mem:
                _, old = self._mem.popitem(last=False)
                self._bytes -= old["_bytes"]
        return item

    def batch(self, roots, sequence_ids, frames_src, frames_tgt, T_gt=None, device=None) -> dict:
        src = [self.scan(r, s, f) for r, s, f in zip(roots, sequence_ids, frames_src, strict=True)]
        tgt = [self.scan(r, s, f) for r, s, f in zip(roots, sequence_ids, frames_tgt, strict=True)]
        out = {
            "src_xyz": torch.from_numpy(np.stack([x["xyz"] for x in src])).to(device),
            "src_normals": torch.from_numpy(np.stack([x["normals"] for x in src])).to(device),
            "tgt_xyz": torch.from_numpy(np.stack([x["xyz"] for x in tgt])).to(device),
            "tgt_normals": torch.from_numpy(np.stack([x["normals"] for x in tgt])).to(device),
            "src_graphs": collate_graphs([x["graphs"] for x in src], device),
            "tgt_graphs": collate_graphs([x["graphs"] for x in tgt], device),
        }
        out.update(dense_batch(tgt, device))
        if self.loss_points > 0 and all("dense_xyz" in x for x in src):
            out["src_loss_xyz"] = torch.from_numpy(np.stack([strided(x["dense_xyz"], self.loss_points) for x in src])).to(device)
            if all("dense_planarity" in x for x in src):  # the same points' planarity (invariant under motion)
                out["src_loss_planarity"] = torch.from_numpy(
                    np.stack([strided(x["dense_planarity"], self.loss_points) for x in src])).to(device)
        if all("planarity" in x for x in src):
            out["src_planarity"] = torch.from_numpy(np.stack([x["planarity"] for x in src])).to(device)
        if T_gt is not None:
            T = np.asarray(np.stack([np.asarray(t, dtype=np.float64) for t in T_gt])).reshape(-1, 4, 4)
            out["T_gt"] = torch.from_numpy(T).to(device) if np.isfinite(T).all() else None
        return out

    def batch_from_rows(self, rows: list[dict], device=None) -> dict:
        return self.batch(
            [r["root"] for r in rows],
            [r["sequence_id"] for r in rows],
            [r["frame_src"] for r in rows],
            [r["frame_tgt"] for r in rows],
            [r["T_gt"] for r in rows],
            device,
        )
