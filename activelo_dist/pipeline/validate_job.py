"""Pool validation as a Ray Data job: ``data.validate.quarantine`` over blocks of the catalog.

The driver used to check every sequence itself, one after another (poses, calib, times, a
sample of scans): a few ms per tiny sequence and tens of ms per real one, so minutes at 10⁵
and hours at 10⁶ on one core before any work started. Here each block of catalog rows is
checked by a worker with the very same function (same problems, same messages); the driver
only concatenates one small report table. Small catalogs (or no Ray) stay in-process.

strict: the report is gathered first and the first bad sequence *in catalog order* is raised
with the error ``quarantine(strict=True)`` gives, so the message does not depend on which
worker got there first.
"""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pyarrow as pa

from activelo_dist.data.catalog import validate_catalog
from activelo_dist.data.validate import ScanCheck, quarantine

logger = logging.getLogger(__name__)

# Below this many rows the job is not worth a Ray Data pass.
MIN_ROWS_FOR_RAY = 2000
ROWS_PER_BATCH = 256


def _check_block(batch: pa.Table, strict: bool, point_columns: int, check_scans: ScanCheck, sample_size: int) -> pa.Table:
    """Ray Data UDF: catalog rows (+ row_index) → (row_index, ok, reasons JSON)."""
    idx = batch.column("row_index").to_numpy(zero_copy_only=False)
    rows = batch.drop_columns(["row_index"])
    _, report = quarantine(rows, strict=False, point_columns=point_columns, check_scans=check_scans,
                           sample_size=sample_size)
    bad = {r["sequence_id"]: r["reasons"] for r in report}
    ids = rows.column("sequence_id").to_pylist()
    return pa.table({
        "row_index": pa.array(idx, pa.int64()),
        "ok": pa.array([s not in bad for s in ids]),
        "reasons": pa.array([json.dumps(bad.get(s, [])) for s in ids]),
    })


def quarantine_pool(catalog: pa.Table, strict: bool, point_columns: int = 4, check_scans: ScanCheck = "sample",
                    sample_size: int = 8, use_ray: bool | None = None) -> tuple[pa.Table, list[dict]]:
    """``data.validate.quarantine`` with the per-sequence checks on Ray Data workers.

    ``use_ray=None``: Ray Data when Ray is up and the catalog has ``MIN_ROWS_FOR_RAY`` rows or
    more. Returns ``(catalog of the good sequences, report)`` like ``quarantine``.
    """
    catalog = validate_catalog(catalog, "catalog")
    n = catalog.num_rows
    if use_ray is None:
        import ray

        use_ray = ray.is_initialized() and n >= MIN_ROWS_FOR_RAY
    if not use_ray or n == 0:
        return quarantine(catalog, strict, point_columns, check_scans, sample_size)
    import ray

    from activelo_dist.pipeline.ray_utils import init_ray

    init_ray()  # asked for Ray explicitly: join or start one (no-op when it is up)

    par = max(1, int(ray.cluster_resources().get("CPU", 1)))
    per_block = max(1, math.ceil(n / (4 * par)))
    rows = catalog.append_column("row_index", pa.array(np.arange(n, dtype=np.int64)))
    ds: ray.data.Dataset = ray.data.from_arrow([rows.slice(s, per_block) for s in range(0, n, per_block)])
    # ray's stubs take a one-argument UDF; the extra arguments come through fn_kwargs
    ds = ds.map_batches(_check_block, batch_size=min(ROWS_PER_BATCH, per_block), batch_format="pyarrow", num_cpus=1,  # type: ignore[arg-type]
                        fn_kwargs={"strict": False, "point_columns": point_columns, "check_scans": check_scans,
                                   "sample_size": sample_size})
    parts = [t for t in ray.get(list(ds.to_arrow_refs())) if t.num_rows]
    res = pa.concat_tables(parts).sort_by("row_index")
    if res.num_rows != n:
        raise RuntimeError(f"validation job returned {res.num_rows} rows for {n} catalog rows")
    ok = res.column("ok").to_numpy(zero_copy_only=False)
    bad = np.flatnonzero(~ok)
    if strict and len(bad):
        quarantine(catalog.slice(int(bad[0]), 1), True, point_columns, check_scans, sample_size)  # raises its error
    ids, roots = catalog.column("sequence_id"), catalog.column("root")
    reasons = res.column("reasons")
    report = [{"sequence_id": ids[int(i)].as_py(), "root": str(roots[int(i)].as_py()),
               "reasons": json.loads(reasons[int(i)].as_py())} for i in bad]
    if report:
        logger.warning("quarantined %d of %d sequences: %s", len(report), n,
                       ", ".join(r["sequence_id"] for r in report[:10]))
    return catalog.filter(pa.array(ok)), report
