"""Ray Data job: ITSS features of every catalog row → ``features.parquet``.

One catalog row per sequence; each worker task runs ``data.features_io.sequence_features`` on
the rows of its batch one after another, which streams the scans (two in memory at most). A
batch holds about ``PAIRS_PER_BATCH`` scan pairs of work (``rows_per_batch``): one row per batch
cost ~4 ms of Ray Data bookkeeping per sequence, more than the work of a short sequence
(benchmarks/perf/pool_scale.py), while a real 1000-scan sequence still gets a batch of its own.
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

from activelo_dist.data.features_io import FeatureParams, feature_params, sequence_features
from activelo_dist.data.kitti import sequence_fingerprint
from activelo_dist.data.outputs import temp_path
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
        ("trajectory_source", pa.string()),  # "gt" or "estimated:<method>" ("" where it failed)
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
    out.update(row_index=row_index, sequence_id=sequence_id, root=root, error=message, trajectory_source="",
               node_frames=[], theta=[],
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
    p = feature_params(params)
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
    """Features of every catalog row, in catalog order, as one table (``compute_features_to_file``
    streams them into a file instead). ``use_ray=False`` runs in this process."""
    p = feature_params(params)
    n = catalog.num_rows
    if n == 0:
        raise DataError("features: the catalog selection is empty; nothing to compute")
    t0 = time.perf_counter()
    parts = [t.cast(FEATURES_SCHEMA) for t in _feature_parts(catalog, p, use_ray, concurrency, ray_cfg, rows_per_block)]
    out = (pa.concat_tables(parts) if parts else FEATURES_SCHEMA.empty_table()).sort_by("row_index")
    logger.info("features of %d sequences in %.1f s (%s)", n, time.perf_counter() - t0, "ray" if use_ray else "local")
    return out


# Columns the driver needs of the features table (quarantine, Eq. 8-10 scores, intervals, budgets,
# the result): everything else (the per-node lists above all) stays in the file.
DRIVER_COLUMNS = ["row_index", "sequence_id", "error", "trajectory_source", "n_frames", "theta_std", "l_std", "v_mean", "v_std",
                  "turn_speed_sum", "length_m", "s_o", "param_frame_stride"]


def _file_meta(key: str, extra_meta: dict | None = None, base: dict | None = None) -> dict:
    meta = dict(base or {})
    meta[b"activelo.features_key"] = key.encode()
    meta[b"activelo.written_by"] = b"activelo itss"
    for k, v in (extra_meta or {}).items():
        meta[f"activelo.{k}".encode()] = json.dumps(v, default=str).encode()
    return meta


def compute_features_to_file(catalog: pa.Table, params: FeatureParams | dict | None, path: str | Path, key: str, *,
                             use_ray: bool = True, concurrency: int | None = None, ray_cfg: RayConfig | None = None,
                             rows_per_block: int | None = None, columns: list[str] | None = None) -> pa.Table:
    """``compute_features`` streamed into ``path`` (features.parquet in catalog order, ``key`` in its
    metadata); returns only ``columns`` (default ``DRIVER_COLUMNS``) of it.

    With Ray the blocks are written as they arrive (in order) and dropped, so the driver never
    holds the whole table: its per-node lists are ~3 KB a sequence, ~3 GB at 10⁶ sequences, while
    the driver's columns are ~0.1 KB. Written to a temporary name and renamed: a failed job leaves
    no partial file.
    """
    p = feature_params(params)
    cols = list(columns or DRIVER_COLUMNS)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    t0 = time.perf_counter()
    n = catalog.num_rows
    if n == 0:
        raise DataError("features: the catalog selection is empty; nothing to compute")
    narrow: list[pa.Table] = []
    last, ordered = -1, True
    try:
        with pq.ParquetWriter(tmp, FEATURES_SCHEMA.with_metadata(_file_meta(key))) as writer:
            for part in _feature_parts(catalog, p, use_ray, concurrency, ray_cfg, rows_per_block):
                part = part.cast(FEATURES_SCHEMA).sort_by("row_index")
                idx = part.column("row_index").to_numpy()
                ordered = ordered and (len(idx) == 0 or idx[0] > last)  # blocks come in catalog order
                last = max(last, int(idx[-1])) if len(idx) else last
                writer.write_table(part)
                narrow.append(part.select(cols).combine_chunks())
        if not ordered:  # not expected (preserve_order); sorted here at the cost of the whole table once
            logger.warning("features: blocks came out of catalog order; sorting %s in memory", path)
            pq.write_table(pq.read_table(tmp).sort_by("row_index"), tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    out = pa.concat_tables(narrow) if narrow else FEATURES_SCHEMA.empty_table().select(cols)
    if not ordered:
        out = out.sort_by("row_index")
    if out.num_rows != n:
        raise ActiveLOError(f"features: {out.num_rows} rows came back for {n} catalog rows")
    logger.info("features of %d sequences in %.1f s (%s) -> %s", n, time.perf_counter() - t0,
                "ray" if use_ray else "local", path)
    return out


def _feature_parts(catalog: pa.Table, p: FeatureParams, use_ray: bool, concurrency: int | None,
                   ray_cfg: RayConfig | None, rows_per_block: int | None):
    """The feature rows of ``catalog`` as tables, in catalog order (Ray blocks as they finish)."""
    rows = _with_row_index(catalog)
    if not use_ray:
        yield features_for_rows(rows, p.as_dict())
        return
    import ray

    from activelo_dist.pipeline.ray_utils import init_ray

    init_ray(ray_cfg)
    n = rows.num_rows
    batch = rows_per_batch(catalog, p.frame_stride, p.max_scan_pairs)
    par = concurrency or max(1, int(ray.cluster_resources().get("CPU", 1)))
    per_block = rows_per_block or max(1, min(1000, math.ceil(n / (4 * par))))
    ds: ray.data.Dataset = ray.data.from_arrow([rows.slice(s, per_block) for s in range(0, n, per_block)])
    ds = ds.map_batches(features_for_rows, batch_size=min(batch, per_block), batch_format="pyarrow",  # type: ignore[arg-type]
                        fn_kwargs={"params": p.as_dict()}, num_cpus=1, concurrency=par)
    ds.context.execution_options.preserve_order = True  # blocks in input order: the file in catalog order
    for part in ds.iter_batches(batch_size=None, batch_format="pyarrow"):
        if isinstance(part, pa.Table) and part.num_rows:
            yield part


def rewrite_features(path: str | Path, key: str, columns: dict[str, np.ndarray], row_index: np.ndarray,
                     extra_meta: dict | None = None, batch_rows: int = 65_536) -> Path:
    """Rewrite features.parquet with ``columns`` (one value per row of ``row_index``, the file's rows
    in file order) replaced or added, a batch of rows at a time (the per-node lists never all in
    memory). Temporary name, renamed."""
    path = Path(path)
    src = pq.ParquetFile(path)
    base = src.schema_arrow
    keep = [f for f in base if f.name not in columns]
    schema = pa.schema(keep + [pa.field(k, pa.array(v[:0]).type) for k, v in columns.items()],
                       metadata=_file_meta(key, extra_meta, base.metadata))
    keep_names = [f.name for f in keep]
    n = src.metadata.num_rows
    if len(row_index) != n:
        raise ActiveLOError(f"{path}: {n} rows, {len(row_index)} expected")
    for k, v in columns.items():
        if len(v) != n:
            raise ActiveLOError(f"{path}: column {k} has {len(v)} values for {n} rows")
    tmp = temp_path(path)
    off = 0
    try:
        with pq.ParquetWriter(tmp, schema) as writer:
            for b in src.iter_batches(batch_size=batch_rows, columns=[f.name for f in keep]):
                m = b.num_rows
                if not np.array_equal(b.column(keep_names.index("row_index")).to_numpy(), row_index[off:off + m]):
                    raise ActiveLOError(f"{path}: rows {off}-{off + m} are not the rows the columns are for")
                arrays = [*b.columns, *(pa.array(v[off:off + m]) for v in columns.values())]
                writer.write_table(pa.Table.from_arrays(arrays, schema=schema))
                off += m
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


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


def read_cached_features(path: str | Path, key: str, columns: list[str] | None = None) -> pa.Table | None:
    """The cached per-sequence features if ``path`` holds them for this key, else None; only
    ``columns`` of them when given (the file is checked for every FEATURES_SCHEMA column either way)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        schema = pq.read_schema(path)
        meta = schema.metadata or {}
        if meta.get(b"activelo.features_key", b"").decode() != key:
            logger.info("%s: features cache is for another catalog/parameters; recomputing", path)
            return None
        missing = [f.name for f in FEATURES_SCHEMA if f.name not in schema.names]
        if missing:
            logger.info("%s: features cache lacks columns %s; recomputing", path, missing)
            return None
        names = list(columns) if columns else [f.name for f in FEATURES_SCHEMA]
        table = pq.read_table(path, columns=names)
    except (pa.ArrowInvalid, OSError) as exc:
        logger.warning("%s: unreadable features cache (%s); recomputing", path, exc)
        return None
    return table.cast(pa.schema([FEATURES_SCHEMA.field(c) for c in names]))
