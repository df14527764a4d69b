"""Pool catalog: ``catalog.parquet``, one row per sequence.

Columns (the data contract; docs/synth.md "On disk" lists the extra ones of synthetic pools):
sequence_id, root, domain, weather, snow_rate, n_dynamic, n_frames, n_scans, length_m, split
(pool|test), group. Extra columns are allowed and kept.

Optional column ``pose_source`` (``data catalog`` and ``data import`` write it): where the
sequence's trajectory comes from: ``gt`` (``poses/<id>.txt``, ground truth), ``topic`` (a pose
topic of the bag, written to ``poses/<id>.txt`` by ``data import``), ``estimated:<method>``
(``poses_est/<method>/<id>.txt``, ``data trajectories``) or ``none``. A catalog without the column
reads as all ``gt``. ``length_m`` is the length of that trajectory, and null where there is none
(``pose_source == none``): a null length counts as 0 in sums and summaries, and a metres budget
or ITSS needs a trajectory first.

A catalog is either one parquet file or a folder of parquet shards (``part-00000.parquet``, …,
one per shard as a cluster job writes them); ``read_catalog`` accepts both and every command
goes through it. Shards are read in file-name order, so row order is reproducible.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from activelo_dist.data.kitti import KittiSequence, check_sequence_id
from activelo_dist.data.outputs import temp_path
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
SPLITS = ("pool", "test", "val")
NULLABLE = {"length_m"}  # null: no trajectory (pose_source == none)
POSE_SOURCES = ("gt", "topic", "none")  # and "estimated:<method>"


def check_pose_source(value: str, source: str = "catalog") -> str:
    v = str(value)
    if v in POSE_SOURCES or (v.startswith("estimated:") and len(v) > len("estimated:")):
        return v
    raise DataError(f"{source}: pose_source {v!r} is not one of gt, topic, estimated:<method>, none")


def pose_sources(table: pa.Table) -> list[str]:
    """The ``pose_source`` of each row (``gt`` for a catalog without the column)."""
    if "pose_source" not in table.column_names:
        return ["gt"] * table.num_rows
    return [str(v) for v in table.column("pose_source").to_pylist()]


def _check_unique(ids: pa.ChunkedArray, source: str) -> None:
    if pc.count_distinct(ids).as_py() == len(ids):
        return
    counts = pc.value_counts(ids).flatten()
    dups = sorted(v.as_py() for v, c in zip(counts[0], counts[1], strict=True) if c.as_py() > 1)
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
        if cols[field.name].null_count and field.name not in NULLABLE:
            raise DataError(f"{source}: column '{field.name}' has {cols[field.name].null_count} null values")
    extra = [c for c in table.column_names if c not in cols]
    out = pa.table({**cols, **{c: table.column(c) for c in extra}})
    for sid in out.column("sequence_id").to_pylist():  # ids become cache and output folder names
        check_sequence_id(sid, source)
    _check_unique(out.column("sequence_id"), source)
    if "pose_source" in out.column_names:
        for v in pc.unique(out.column("pose_source")).to_pylist():
            check_pose_source(v, source)
    bad_split = sorted(set(pc.unique(out.column("split")).to_pylist()) - set(SPLITS))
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
    tmp = temp_path(path)
    try:
        pq.write_table(table.replace_schema_metadata(meta), tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise DataError(f"{path}: cannot write the catalog ({exc.strerror or exc})") from None
    return path


SHARD_PATTERN = "part-{:05d}.parquet"
CHUNK_ROWS = 10_000  # build_catalog: rows per columnar chunk


def write_catalog_shards(table: pa.Table, folder: str | Path, rows_per_shard: int) -> list[Path]:
    """Write a catalog as a folder of parquet shards of ``rows_per_shard`` rows each (atomically per
    shard); stale ``part-*.parquet`` shards of an earlier, larger write are removed."""
    if rows_per_shard < 1:
        raise DataError(f"{folder}: rows_per_shard must be >= 1, got {rows_per_shard}")
    folder = Path(folder)
    if folder.is_file():
        raise DataError(f"{folder}: is a file; a sharded catalog is written to a folder")
    table = validate_catalog(table, str(folder))
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, start in enumerate(range(0, table.num_rows, rows_per_shard)):
        path = folder / SHARD_PATTERN.format(k)
        tmp = temp_path(path)
        pq.write_table(table.slice(start, rows_per_shard), tmp)
        os.replace(tmp, path)
        paths.append(path)
    keep = {p.name for p in paths}
    for stale in folder.glob("part-*.parquet"):
        if stale.name not in keep:
            stale.unlink()
    return paths


def catalog_files(path: str | Path) -> list[Path]:
    """The parquet file(s) of a catalog: the file itself, or a folder's ``*.parquet`` in name order."""
    path = Path(path)
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.glob("*.parquet") if p.is_file())
        if not files:
            raise DataError(f"{path}: catalog folder holds no *.parquet shard")
        return files
    raise DataError(f"{path}: catalog not found (build one with 'activelo data catalog' or 'activelo data synth')")


def catalog_exists(path: str | Path) -> bool:
    """A catalog file, or a folder with at least one parquet shard."""
    path = Path(path)
    return path.is_file() or (path.is_dir() and any(path.glob("*.parquet")))


def read_catalog(path: str | Path) -> pa.Table:
    """A catalog file or a folder of shards → one validated table (ids unique across shards)."""
    parts = []
    for f in catalog_files(path):
        try:
            parts.append(validate_catalog(pq.read_table(f), str(f)))
        except (pa.ArrowInvalid, OSError) as exc:
            raise DataError(f"{f}: not a readable parquet catalog ({exc})") from None
    if len(parts) == 1:
        return parts[0]
    try:
        table = pa.concat_tables(parts, promote_options="default")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as exc:
        raise DataError(f"{path}: shards with incompatible extra columns ({exc})") from None
    return validate_catalog(table, str(path))


class Catalog:
    """A validated catalog table with the questions every command asks of it.

    ``Catalog.read(path)`` reads a file or a folder of shards (``read_catalog``); ``Catalog(table)``
    validates an in-memory table. Columnar throughout: ``pool_ids()`` is an arrow array, so a pool
    of a million sequences never becomes a million Python strings unless a caller asks
    (``ids()``, ``rows()``).
    """

    def __init__(self, table: pa.Table, source: str = "catalog", *, validated: bool = False):
        self.table = table if validated else validate_catalog(table, source)
        self.source = source

    @classmethod
    def read(cls, path: str | Path) -> Catalog:
        return cls(read_catalog(path), str(path), validated=True)

    def __len__(self) -> int:
        return self.table.num_rows

    def _where(self, mask, what: str) -> Catalog:
        return Catalog(self.table.filter(mask), f"{self.source} ({what})", validated=True)

    def split(self, name: str, *, required: bool = False) -> Catalog:
        """Rows with ``split == name``; ``required``: a DataError naming the file when there are none."""
        out = self._where(pc.equal(self.table.column("split"), name), f"split {name}")
        if required and len(out) == 0:
            raise DataError(f"{self.source}: no sequences with split == {name!r}")
        return out

    def pool(self) -> Catalog:
        return self.split("pool")

    def domain(self, name: str) -> Catalog:
        return self._where(pc.equal(self.table.column("domain"), name), f"domain {name}")

    def id_array(self) -> pa.Array:
        return self.table.column("sequence_id").combine_chunks()

    def pool_ids(self) -> pa.Array:
        """Ids of the pool sequences, in catalog order (an arrow array)."""
        return self.pool().id_array()

    def ids(self) -> list[str]:
        return self.table.column("sequence_id").to_pylist()

    def rows(self) -> list[dict]:
        return self.table.to_pylist()

    def has_split(self, name: str) -> bool:
        return bool(pc.any(pc.equal(self.table.column("split"), name)).as_py())

    def count(self, split: str, domain: str | None = None) -> int:
        c = self.split(split)
        return len(c if domain is None else c.domain(domain))


def sequence_row_from_disk(root: str | Path, sequence_id: str, point_columns: int = 4, **meta) -> dict:
    """A catalog row computed from the files: frame and scan counts, where the trajectory comes
    from (``pose_source``) and its length (None without one).

    ``pose_source``: ``gt`` with ``poses/<id>.txt`` (``topic`` where ``data import`` wrote it from a
    pose topic, per its ``import.json``), else ``estimated:<method>`` with an estimate, else ``none``.
    """
    seq = KittiSequence(root, sequence_id, point_columns)
    _ = seq.Tr  # missing/bad calib fails here, naming the file
    length: float | None = None
    if seq.has_poses:
        seq.check_scans_have_poses()
        length = seq.trajectory_length_m()
        source = _import_meta(seq).get("pose_source", "gt")
    elif seq.estimate_methods():
        T, source = seq.trajectory("estimated")
        p = T[:, :3, 3]
        length = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
    else:
        source = "none"
    row = {
        "sequence_id": str(sequence_id),
        "root": str(Path(root).resolve()),
        "n_frames": int(seq.n_frames),
        "n_scans": int(seq.n_scans),
        "length_m": length,
        "pose_source": source,
    }
    row.update(meta)
    return row


IMPORT_META = "import.json"  # written by ``data import`` into each sequence folder, last (completion marker)


def _import_meta(seq: KittiSequence) -> dict:
    path = seq.seq_dir / IMPORT_META
    if not path.is_file():
        return {}
    try:
        return dict(json.loads(path.read_text()))
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: unreadable import record ({exc})") from None


def build_catalog(
    kitti_root: str | Path,
    split: str = "pool",
    domain: str = "general",
    weather: str = "clear",
    group: str = "",
    point_columns: int = 4,
    sequence_ids: list[str] | None = None,
) -> pa.Table:
    """Catalog an existing KITTI-layout root: every ``sequences/<id>``, with or without
    ``poses/<id>.txt`` (``pose_source`` says which; ``sequence_row_from_disk``)."""
    root = Path(kitti_root)
    seq_root = root / "sequences"
    if not seq_root.is_dir():
        raise DataError(f"{root}: not a KITTI odometry root (no 'sequences/' folder)")
    ids = sequence_ids or sorted(p.name for p in seq_root.iterdir() if p.is_dir())
    # rows become a columnar table every CHUNK_ROWS sequences, so a 10⁵-10⁶ sequence root never
    # holds one Python dict per sequence (driver peak RSS stays flat in the pool size)
    parts: list[pa.Table] = []
    rows: list[dict] = []
    for sid in ids:
        rows.append(
            sequence_row_from_disk(
                root, sid, point_columns, split=split, domain=domain, weather=weather, group=group, snow_rate=0.0
            )
        )
        if len(rows) >= CHUNK_ROWS:
            parts.append(make_catalog(rows))
            rows = []
    if rows:
        parts.append(make_catalog(rows))
    if not parts:
        raise DataError(f"{root}: no sequence folder under sequences/")
    return validate_catalog(pa.concat_tables(parts), str(root)) if len(parts) > 1 else parts[0]


SUMMARY_MAX_SEQUENCES = 50  # per-sequence lines of the summary; larger catalogs list the first ones


def summarize_catalog(table: pa.Table, max_sequences: int = SUMMARY_MAX_SEQUENCES) -> str:
    """Readable summary: sequences per split/group/weather, frames, scans, length.

    Columnar (one group-by), so a 10⁶-row catalog summarises in well under a second; the
    per-sequence listing stops after ``max_sequences`` lines and says how many it left out.
    """
    n = table.num_rows
    tot = {c: pc.sum(table.column(c)).as_py() or 0 for c in ("n_frames", "n_scans", "length_m")}
    lines = [f"{n} sequences, {tot['n_frames']} poses, {tot['n_scans']} scans, {tot['length_m'] / 1000:.2f} km"]
    g = table.group_by(["split", "group", "weather"]).aggregate(
        [("sequence_id", "count"), ("n_frames", "sum"), ("n_scans", "sum"), ("length_m", "sum"),
         ("snow_rate", "min"), ("snow_rate", "max")]
    ).sort_by([("split", "ascending"), ("group", "ascending"), ("weather", "ascending")])
    lines.append(f"{'split':<6} {'group':<10} {'weather':<8} {'seqs':>5} {'poses':>8} {'scans':>7} {'km':>8} {'snow mm/h':>10}")
    for r in g.to_pylist():
        lo, hi = r["snow_rate_min"], r["snow_rate_max"]
        lines.append(
            f"{r['split']:<6} {r['group'] or '-':<10} {r['weather']:<8} {r['sequence_id_count']:>5} "
            f"{r['n_frames_sum']:>8} {r['n_scans_sum']:>7} {(r['length_m_sum'] or 0.0) / 1000:>8.2f} "
            f"{(f'{lo:.1f}-{hi:.1f}' if hi > 0 else '-'):>10}"
        )
    lines.append("")
    lines.append(f"{'sequence':<14} {'split':<5} {'group':<9} {'domain':<8} {'weather':<7} {'poses':>6} {'scans':>6} {'length m':>9}")
    cols = ["sequence_id", "split", "group", "domain", "weather", "n_frames", "n_scans", "length_m"]
    order = pc.sort_indices(table, sort_keys=[("split", "ascending"), ("sequence_id", "ascending")])
    shown = table.select(cols).take(order[:max_sequences]) if n > max_sequences else table.select(cols).take(order)
    for r in shown.to_pylist():
        lines.append(
            f"{r['sequence_id']:<14} {r['split']:<5} {r['group'] or '-':<9} {r['domain']:<8} "
            f"{r['weather']:<7} {r['n_frames']:>6} {r['n_scans']:>6} "
            + (f"{r['length_m']:>9.1f}" if r["length_m"] is not None else f"{'-':>9}")
        )
    if n > max_sequences:
        lines.append(f"… {n - max_sequences} more sequences (not listed)")
    return "\n".join(lines)
