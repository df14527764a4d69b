"""Ray Data job: ITSS features of every catalog row → ``features.parquet``.

One catalog row per sequence; each worker task runs ``data.features_io.sequence_features`` on
the rows of its batch one after another, which streams the scans (two in memory at most). A
batch holds about ``PAIRS_PER_BATCH`` scan pairs of work (``rows_per_batch``): one row per batch
cost ~4 ms of Ray Data bookkeeping per sequence, more than the work of a short sequence
(benchmarks/pool_scale.py), while a real 1000-scan sequence still gets a batch of its own.
The catalog is cut into blocks, at least four per worker, so the rows spread over all workers.
Per-sequence failures are caught in the worker and returned as a row with ``error`` set; the
driver quarantines them (or fails, with ``strict``).

Pool-level columns (F_Var, F_Impor, score; Eq. 8-9) are added on the driver by
``pipeline.itss.add_pool_scores`` because they normalise over the whole pool.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from activelo_dist.data.features_io import FeatureParams, sequence_features
from activelo_dist.data.kitti import sequence_fingerprint
from activelo_dist.errors import ActiveLOError, DataError

if TYPE_CHECKING:  # Ray workers import this module; the config comes from the caller
    from activelo_dist.config import RayConfig

logger = logging.getLogger(__name__)

_PARAM_FIELDS = [
    ("param_resample_step_m", pa.float64()),
    ("param_window_m", pa.float64()),
    ("param_turn_threshold_deg", pa.float64()),
    ("param_nms_radius_m", pa.float64()),
    ("param_stop_gate_m", pa.float64()),
    ("param_lidar_rate_hz", pa.float64()),
    ("param_outlier_eps_m", pa.float64()),
    ("param_frame_stride", pa.int64()),
    ("param_max_scan_pairs", pa.int64()),
    ("param_point_columns", pa.int64()),
]

# Per-sequence columns written by the job (before the pool-level scores).
FEATURES_SCHEMA = pa.schema(
    [
        ("row_index", pa.int64()),  # position in the (filtered) catalog: global tie-break key
        ("sequence_id", pa.string()),
        ("root", pa.string()),
        ("error", pa.string()),  # "" when fine; else why the sequence was quarantined
        ("n_frames", pa.int64()),
        ("n_nodes", pa.int64()),
        ("n_inner_nodes", pa.int64()),
        ("node_frames", pa.list_(pa.int64())),
        ("theta", pa.list_(pa.float64())),  # rad, Eq. 1
        ("edge_length", pa.list_(pa.float64())),  # m, Eq. 3
        ("edge_speed", pa.list_(pa.float64())),  # m/s, Eq. 3
        ("theta_mean", pa.float64()),  # Eq. 2
        ("theta_std", pa.float64()),
        ("l_mean", pa.float64()),  # Eq. 5
        ("l_std", pa.float64()),
        ("v_mean", pa.float64()),  # Eq. 4
        ("v_std", pa.float64()),
        ("turn_speed_sum", pa.float64()),  # Eq. 9 first term, rad·m/s
        ("length_m", pa.float64()),  # Eq. 9 second term numerator
        ("s_o", pa.float64()),  # Eq. 7
        ("n_outliers", pa.int64()),
        ("n_points", pa.int64()),
        ("n_scan_pairs", pa.int64()),
        ("trajectory_seconds", pa.float64()),
        ("outlier_seconds", pa.float64()),
        ("params_hash", pa.string()),
        *_PARAM_FIELDS,
    ]
)


def _error_row(row_index: int, sequence_id: str, root: str, message: str, params: FeatureParams) -> dict:
    nan = float("nan")
    out: dict[str, Any] = {f.name: None for f in FEATURES_SCHEMA}
    out.update(row_index=row_index, sequence_id=sequence_id, root=root, error=message, node_frames=[], theta=[],
               edge_length=[], edge_speed=[], params_hash=params.hash(),
               **{f"param_{k}": v for k, v in params.as_dict().items()})
    for name in ("theta_mean", "theta_std", "l_mean", "l_std", "v_mean", "v_std", "turn_speed_sum", "length_m", "s_o"):
        out[name] = nan
    for name in ("n_frames", "n_nodes", "n_inner_nodes", "n_outliers", "n_points", "n_scan_pairs"):
        out[name] = 0
    out["trajectory_seconds"] = out["outlier_seconds"] = 0.0
    return out


def features_for_rows(batch: pa.Table, params: dict) -> pa.Table:
    """Ray Data UDF (also callable directly): catalog rows → feature rows (FEATURES_SCHEMA)."""
    p = FeatureParams.from_any(params)
    rows = []
    d = batch.to_pydict()
    for i in range(batch.num_rows):
        sid, root, ridx = str(d["sequence_id"][i]), str(d["root"][i]), int(d["row_index"][i])
        try:
            r = sequence_features(root, sid, p)
            r.update(row_index=ridx, root=root, error="")
        except (ActiveLOError, ValueError, OSError) as exc:
            logger.warning("sequence %s (%s): features failed: %s", sid, root, exc)
            r = _error_row(ridx, sid, root, f"{type(exc).__name__}: {exc}", p)
        rows.append(r)
    return pa.Table.from_pylist(rows, schema=FEATURES_SCHEMA)


PAIRS_PER_BATCH = 64  # scan pairs of work per Ray Data batch (≈ 0.1-1 s on one core)


def rows_per_batch(catalog: pa.Table, frame_stride: int = 1, max_pairs: int = 0, pairs_per_batch: int = PAIRS_PER_BATCH,
                   cap: int = 256) -> int:
    """Sequences per Ray Data batch so that one batch holds about ``pairs_per_batch`` pairs.

    Pairs per sequence are estimated from the catalog's ``n_scans`` (mean over the rows), the
    stride and the cap on pairs; 1 for pools of long sequences, up to ``cap`` for tiny ones.
    """
    if catalog.num_rows == 0 or "n_scans" not in catalog.column_names:
        return 1
    mean_scans = float(pc.mean(catalog.column("n_scans")).as_py() or 0.0)
    pairs = max(1.0, mean_scans / max(1, frame_stride) - 1.0)
    if max_pairs > 0:
        pairs = min(pairs, float(max_pairs))
    return int(min(cap, max(1, round(pairs_per_batch / pairs))))


def _with_row_index(catalog: pa.Table) -> pa.Table:
    cols = catalog.select(["sequence_id", "root"])
    return cols.append_column("row_index", pa.array(np.arange(cols.num_rows, dtype=np.int64)))


def compute_features(catalog: pa.Table, params: FeatureParams | dict | None = None, *, use_ray: bool = True,
                     concurrency: int | None = None, ray_cfg: RayConfig | None = None, rows_per_block: int | None = None) -> pa.Table:
    """Features of every catalog row, in catalog order. ``use_ray=False`` runs in this process."""
    p = FeatureParams.from_any(params)
    rows = _with_row_index(catalog)
    batch = rows_per_batch(catalog, p.frame_stride, p.max_scan_pairs)
    n = rows.num_rows
    if n == 0:
        raise DataError("features: the catalog selection is empty; nothing to compute")
    t0 = time.perf_counter()
    if not use_ray:
        out = features_for_rows(rows, p.as_dict())
    else:
        import ray

        from activelo_dist.pipeline.ray_utils import init_ray

        init_ray(ray_cfg)
        par = concurrency or max(1, int(ray.cluster_resources().get("CPU", 1)))
        # Small blocks so the heavy rows spread over every worker (≥ 4 blocks per worker).
        per_block = rows_per_block or max(1, min(1000, math.ceil(n / (4 * par))))
        blocks = [rows.slice(s, per_block) for s in range(0, n, per_block)]
        ds: ray.data.Dataset = ray.data.from_arrow(blocks)
        # ray's stubs take a one-argument UDF; params comes through fn_kwargs
        ds = ds.map_batches(features_for_rows, batch_size=min(batch, per_block), batch_format="pyarrow",  # type: ignore[arg-type]
                            fn_kwargs={"params": p.as_dict()}, num_cpus=1, concurrency=par)
        parts = ray.get(list(ds.to_arrow_refs()))
        out = pa.concat_tables([t.cast(FEATURES_SCHEMA) for t in parts if t.num_rows]) if parts else FEATURES_SCHEMA.empty_table()
    out = out.sort_by("row_index")
    logger.info("features of %d sequences in %.1f s (%s)", n, time.perf_counter() - t0, "ray" if use_ray else "local")
    return out


# ---------------------------------------------------------------------------------------------
# cache
# ---------------------------------------------------------------------------------------------
def catalog_key(catalog: pa.Table, content: bool = True) -> str:
    """Hash of what determines the per-sequence features on the catalog side.

    ``content``: include each sequence's file fingerprint (``kitti.sequence_fingerprint``: size and
    mtime of the pose file, calib, times and every scan), so a fixed scan or an edited pose file
    is recomputed instead of reused.
    """
    cols = [c for c in ("sequence_id", "root", "n_frames", "n_scans") if c in catalog.column_names]
    d = {c: catalog.column(c).to_pylist() for c in cols}
    if content:
        d["files"] = [sequence_fingerprint(r, s) for r, s in zip(d["root"], d["sequence_id"], strict=True)]
    blob = json.dumps(d, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def cache_key(catalog: pa.Table, params: FeatureParams) -> str:
    return hashlib.sha256(f"{catalog_key(catalog)}:{params.hash()}".encode()).hexdigest()[:16]


def write_features(table: pa.Table, path: str | Path, key: str, extra_meta: dict | None = None) -> Path:
    """Write features.parquet atomically; the cache key (and any extra JSON) go in the metadata."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(table.schema.metadata or {})
    meta[b"activelo.features_key"] = key.encode()
    meta[b"activelo.written_by"] = b"activelo itss"
    for k, v in (extra_meta or {}).items():
        meta[f"activelo.{k}".encode()] = json.dumps(v, default=str).encode()
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table.replace_schema_metadata(meta), tmp)
    os.replace(tmp, path)
    return path


def read_cached_features(path: str | Path, key: str) -> pa.Table | None:
    """The cached per-sequence features if ``path`` holds them for this key, else None."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        logger.warning("%s: unreadable features cache (%s); recomputing", path, exc)
        return None
    meta = table.schema.metadata or {}
    if meta.get(b"activelo.features_key", b"").decode() != key:
        logger.info("%s: features cache is for another catalog/parameters; recomputing", path)
        return None
    missing = [f.name for f in FEATURES_SCHEMA if f.name not in table.column_names]
    if missing:
        logger.info("%s: features cache lacks columns %s; recomputing", path, missing)
        return None
    return table.select([f.name for f in FEATURES_SCHEMA]).cast(FEATURES_SCHEMA)
