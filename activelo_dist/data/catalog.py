"""Pool catalog: ``catalog.parquet``, one row per sequence.

Columns (DESIGN.md): sequence_id, root, domain, weather, snow_rate, n_dynamic, n_frames,
n_scans, length_m, split (pool|test), group. Extra columns are allowed and kept.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from activelo_dist.data.kitti import KittiSequence, check_sequence_id
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

CATALOG_SCHEMA = pa.schema(
    [
        ("sequence_id", pa.string()),
        ("root", pa.string()),
        ("domain", pa.string()),
        ("weather", pa.string()),
        ("snow_rate", pa.float64()),
        ("n_dynamic", pa.int64()),
        ("n_frames", pa.int64()),
        ("n_scans", pa.int64()),
        ("length_m", pa.float64()),
        ("split", pa.string()),
        ("group", pa.string()),
    ]
)
REQUIRED = [f.name for f in CATALOG_SCHEMA]
DEFAULTS = {"domain": "general", "weather": "clear", "snow_rate": 0.0, "n_dynamic": 0, "split": "pool", "group": ""}
SPLITS = ("pool", "test")


def _check_unique(ids: list[str], source: str) -> None:
    seen: set[str] = set()
    dups = sorted({i for i in ids if i in seen or seen.add(i)})
    if dups:
        raise DataError(f"{source}: duplicate sequence ids {dups[:10]} (each sequence_id must appear once)")


def validate_catalog(table: pa.Table, source: str = "catalog") -> pa.Table:
    """Check columns and types; cast the required columns to the schema; reject duplicates."""
    missing = [c for c in REQUIRED if c not in table.column_names]
    if missing:
        raise DataError(f"{source}: missing catalog columns {missing}; expected at least {REQUIRED}")
    cols = {}
    for field in CATALOG_SCHEMA:
        col = table.column(field.name)
        try:
            cols[field.name] = col.cast(field.type)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
            raise DataError(f"{source}: column '{field.name}' must be {field.type}, found {col.type} ({exc})") from None
        if cols[field.name].null_count:
            raise DataError(f"{source}: column '{field.name}' has {cols[field.name].null_count} null values")
    extra = [c for c in table.column_names if c not in cols]
    out = pa.table({**cols, **{c: table.column(c) for c in extra}})
    ids = out.column("sequence_id").to_pylist()
    for sid in ids:  # ids become cache and output folder names
        check_sequence_id(sid, source)
    _check_unique(ids, source)
    bad_split = sorted(set(out.column("split").to_pylist()) - set(SPLITS))
    if bad_split:
        raise DataError(f"{source}: unknown split values {bad_split}; expected one of {list(SPLITS)}")
    return out


def make_catalog(rows: list[dict]) -> pa.Table:
    """Rows (dicts) → validated catalog table; missing optional fields take their defaults."""
    if not rows:
        raise DataError("catalog: no sequences")
    full = [{**DEFAULTS, **r} for r in rows]
    keys: list[str] = list(REQUIRED)
    for r in full:
        for k in r:
            if k not in keys:
                keys.append(k)
    data = {k: [r.get(k) for r in full] for k in keys}
    return validate_catalog(pa.table(data), "catalog")


def write_catalog(table: pa.Table, path: str | Path, written_by: str = "activelo") -> Path:
    """Write atomically; the Parquet metadata says which command wrote it (``data.outputs.written_by``)."""
    path = Path(path)
    table = validate_catalog(table, str(path))
    meta = dict(table.schema.metadata or {})
    meta[b"activelo.written_by"] = written_by.encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        pq.write_table(table.replace_schema_metadata(meta), tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise DataError(f"{path}: cannot write the catalog ({exc.strerror or exc})") from None
    return path


def read_catalog(path: str | Path) -> pa.Table:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: catalog not found (build one with 'activelo data catalog' or 'activelo data synth')")
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataError(f"{path}: not a readable parquet catalog ({exc})") from None
    return validate_catalog(table, str(path))


def sequence_row_from_disk(root: str | Path, sequence_id: str, point_columns: int = 4, **meta) -> dict:
    """A catalog row computed from the files: pose and scan counts and trajectory length."""
    seq = KittiSequence(root, sequence_id, point_columns)
    _ = seq.Tr  # missing/bad calib fails here, naming the file
    seq.check_scans_have_poses()
    row = {
        "sequence_id": str(sequence_id),
        "root": str(Path(root).resolve()),
        "n_frames": int(seq.n_poses),
        "n_scans": int(seq.n_scans),
        "length_m": seq.trajectory_length_m(),
    }
    row.update(meta)
    return row


def build_catalog(
    kitti_root: str | Path,
    split: str = "pool",
    domain: str = "general",
    weather: str = "clear",
    group: str = "",
    point_columns: int = 4,
    sequence_ids: list[str] | None = None,
) -> pa.Table:
    """Catalog an existing KITTI-layout root (every ``sequences/<id>`` that has ``poses/<id>.txt``)."""
    root = Path(kitti_root)
    seq_root = root / "sequences"
    if not seq_root.is_dir():
        raise DataError(f"{root}: not a KITTI odometry root (no 'sequences/' folder)")
    ids = sequence_ids or sorted(p.name for p in seq_root.iterdir() if p.is_dir())
    rows = []
    for sid in ids:
        if not (root / "poses" / f"{sid}.txt").is_file():
            logger.warning("%s: no poses/%s.txt; sequence %s left out of the catalog", root, sid, sid)
            continue
        rows.append(
            sequence_row_from_disk(
                root, sid, point_columns, split=split, domain=domain, weather=weather, group=group, snow_rate=0.0
            )
        )
    if not rows:
        raise DataError(f"{root}: no sequence with both sequences/<id>/ and poses/<id>.txt")
    return make_catalog(rows)


def summarize_catalog(table: pa.Table) -> str:
    """Readable summary: sequences per split/group/weather, frames, scans, length."""
    d = table.to_pydict()
    n = len(d["sequence_id"])
    lines = [f"{n} sequences, {sum(d['n_frames'])} poses, {sum(d['n_scans'])} scans, {sum(d['length_m']) / 1000:.2f} km"]
    keys = sorted({(s, g, w) for s, g, w in zip(d["split"], d["group"], d["weather"], strict=True)})
    lines.append(f"{'split':<6} {'group':<10} {'weather':<8} {'seqs':>5} {'poses':>8} {'scans':>7} {'km':>8} {'snow mm/h':>10}")
    for s, g, w in keys:
        idx = [i for i in range(n) if (d["split"][i], d["group"][i], d["weather"][i]) == (s, g, w)]
        snow = [d["snow_rate"][i] for i in idx]
        lines.append(
            f"{s:<6} {g or '-':<10} {w:<8} {len(idx):>5} {sum(d['n_frames'][i] for i in idx):>8} "
            f"{sum(d['n_scans'][i] for i in idx):>7} {sum(d['length_m'][i] for i in idx) / 1000:>8.2f} "
            f"{(f'{min(snow):.1f}-{max(snow):.1f}' if max(snow) > 0 else '-'):>10}"
        )
    lines.append("")
    lines.append(f"{'sequence':<14} {'split':<5} {'group':<9} {'domain':<8} {'weather':<7} {'poses':>6} {'scans':>6} {'length m':>9}")
    order = np.lexsort((np.asarray(d["sequence_id"]), np.asarray(d["split"])))
    for i in order:
        lines.append(
            f"{d['sequence_id'][i]:<14} {d['split'][i]:<5} {d['group'][i] or '-':<9} {d['domain'][i]:<8} "
            f"{d['weather'][i]:<7} {d['n_frames'][i]:>6} {d['n_scans'][i]:>6} {d['length_m'][i]:>9.1f}"
        )
    return "\n".join(lines)
