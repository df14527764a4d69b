"""``activelo data import`` on Ray Data: one task per source (bag, MCAP file or scan folder).

sources ──ray.data.from_items──map(_import_row, one CPU each)──► one summary per source, in
input order; the driver prints a line per source and writes the catalog of everything imported
under ``--out`` (``data.importer.imported_catalog``). A local Ray cluster (127.0.0.1) is started
unless ``ray.address`` / ``RAY_ADDRESS`` names one; ``use_ray=False`` runs in this process.
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from activelo_dist.data.catalog import write_catalog
from activelo_dist.data.drives import open_source
from activelo_dist.data.importer import (
    ImportOptions,
    ImportSummary,
    check_paths,
    import_source,
    imported_catalog,
    sequence_stem,
)
from activelo_dist.errors import DataError

if TYPE_CHECKING:
    from activelo_dist.config import RayConfig

logger = logging.getLogger(__name__)

CATALOG_NAME = "catalog.parquet"


def _import_row(row: dict) -> dict:
    """Ray Data UDF: one source → its summary (bad data is a ``failed`` summary, never an exception)."""
    s = import_source(row["path"], row["out"], ImportOptions(**row["options"]), stem=row["stem"])
    return {"index": row["index"], **{k: v for k, v in asdict(s).items() if k != "sequences"},
            "sequences": list(s.sequences)}


def plan_sources(sources: list[str | Path], out_root: Path) -> list[tuple[Path, str]]:
    """Each source with its sequence-id stem; bad paths, overlaps with ``--out`` and two sources
    of one stem are DataErrors before anything is written."""
    paths = [Path(s) for s in sources]
    if not paths:
        raise DataError("data import: no source given")
    check_paths(paths, out_root)
    out: list[tuple[Path, str]] = []
    seen: dict[str, Path] = {}
    for p in paths:
        stem = sequence_stem(open_source(p))
        if stem in seen:
            raise DataError(f"{p}: gives sequence id {stem!r} like {seen[stem]}; rename one of them")
        seen[stem] = p
        out.append((p, stem))
    return out


def import_drives(sources: list[str | Path], out_root: str | Path, options: ImportOptions | None = None, *,
                  use_ray: bool = True, ray_cfg: RayConfig | None = None, on_summary=None) -> tuple[list[ImportSummary], Path | None]:
    """Import every source into ``out_root``; returns the summaries (input order) and the catalog
    path (None when nothing was imported). ``on_summary(summary)`` is called as each one arrives."""
    options = options or ImportOptions()
    out_root = Path(out_root).expanduser().resolve()
    plan = plan_sources(sources, out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    rows = [{"index": i, "path": str(p), "out": str(out_root), "stem": stem, "options": asdict(options)}
            for i, (p, stem) in enumerate(plan)]
    results: list[dict] = []
    if not use_ray:
        for r in rows:
            results.append(_import_row(r))
            if on_summary:
                on_summary(_summary(results[-1]))
    else:
        import ray

        from activelo_dist.pipeline.ray_utils import init_ray

        init_ray(ray_cfg)
        par = max(1, min(len(rows), int(ray.cluster_resources().get("CPU", 1))))
        ds = ray.data.from_items(rows, override_num_blocks=len(rows)).map(_import_row, num_cpus=1, concurrency=par)
        for r in ds.iter_rows():
            results.append(dict(r))
            if on_summary:
                on_summary(_summary(results[-1]))
    summaries = [_summary(r) for r in sorted(results, key=lambda r: r["index"])]
    try:
        table = imported_catalog(out_root)
    except DataError:
        return summaries, None
    return summaries, write_catalog(table, out_root / CATALOG_NAME, "activelo data import")


def _summary(r: dict) -> ImportSummary:
    fields: dict = {k: (list(v) if k == "sequences" else v) for k, v in r.items() if k != "index"}
    return ImportSummary(**fields)
