"""`activelo data catalog|inspect`."""

from __future__ import annotations

from pathlib import Path

import typer


def _validate(table, source: str, point_columns: int, scans: str, strict: bool, report: Path | None) -> None:
    """Print one line per bad sequence (file and reason) and a summary; DataError when any is bad."""
    from activelo_dist.data.outputs import write_json
    from activelo_dist.data.validate import validate_catalog_sequences
    from activelo_dist.errors import DataError

    res = validate_catalog_sequences(table, point_columns, scans, strict=strict)  # type: ignore[arg-type]
    for r in res["sequences"]:
        for note in r["problems"] + r["notes"]:
            if "unrecognised file" in note and note != (r["problems"] or [""])[0]:  # always listed
                typer.echo(f"{'BAD' if strict else 'note'} {r['sequence_id']}: {note}")
        if not r["ok"]:
            more = f" (+{len(r['problems']) - 1} more)" if len(r["problems"]) > 1 else ""
            typer.echo(f"BAD {r['sequence_id']}: {r['problems'][0]}{more}")
    n_notes = sum(len(r["notes"]) for r in res["sequences"])
    notes = f"; {n_notes} note(s) logged (--strict counts them)" if n_notes else ""
    typer.echo(f"{source}: {res['n_sequences'] - res['n_bad']} of {res['n_sequences']} sequences ok, "
               f"{res['n_bad']} bad{notes}")
    if report is not None:
        write_json(report, {"catalog": source, **res}, "activelo data validate")
        typer.echo(f"wrote {report}")
    if res["n_bad"]:
        raise DataError(f"{source}: {res['n_bad']} bad sequence(s); fix or remove them before a long job")


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @data_app.command("catalog")
    def catalog(
        kitti_root: Path = typer.Argument(..., help="KITTI-layout root holding sequences/ and poses/."),
        out: Path = typer.Option(..., "--out", "-o", help="catalog.parquet to write (a folder with --shard-rows)."),
        split: str = typer.Option("pool", help="Split of every sequence: pool or test."),
        domain: str = typer.Option("general", help="Domain label (general, snowy, …)."),
        weather: str = typer.Option("clear", help="Weather label."),
        group: str = typer.Option("", help="Test group label."),
        point_columns: int = typer.Option(4, help="float32 columns per point in the .bin files."),
        validate: bool = typer.Option(False, "--validate", help="Also run every check of `data validate`; "
                                      "exit 1 when a sequence is bad (the catalog is written either way)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing --out this command did not write."),
        shard_rows: int = typer.Option(0, "--shard-rows", help="Write a folder of parquet shards of this many "
                                       "rows each (0 = one file). Every command reads either form."),
    ) -> None:
        """Build a catalog for an existing KITTI-layout root."""
        from activelo_dist.data.catalog import (
            build_catalog,
            summarize_catalog,
            write_catalog,
            write_catalog_shards,
        )
        from activelo_dist.data.outputs import check_not_dataset, check_output

        check_not_dataset(out, [kitti_root])
        if shard_rows <= 0:  # a sharded catalog is a folder of part-*.parquet (replaced shard by shard)
            check_output(out, "activelo data catalog", force=force, roots=[kitti_root])
        table = build_catalog(kitti_root, split=split, domain=domain, weather=weather, group=group,
                              point_columns=point_columns)
        if shard_rows > 0:
            write_catalog_shards(table, out, shard_rows)
        else:
            write_catalog(table, out, "activelo data catalog")
        typer.echo(summarize_catalog(table))
        typer.echo(f"wrote {out}")
        if validate:
            _validate(table, str(out), point_columns, "all", strict=False, report=None)

    @data_app.command("validate")
    def validate_cmd(
        catalog: Path = typer.Argument(..., help="catalog.parquet"),
        strict: bool = typer.Option(False, "--strict", help="Notes (NaN/inf points the reader drops, no times.txt) "
                                    "count as problems too."),
        scans: str = typer.Option("all", "--scans", help="all: read every scan; sample: size of every scan, "
                                  "contents of 8; none: list them only."),
        out: Path = typer.Option(None, "--out", "-o", help="Write the report as JSON here."),
        force: bool = typer.Option(False, "--force", help="Replace an existing --out this command did not write."),
        point_columns: int = typer.Option(4, help="float32 columns per point in the .bin files."),
    ) -> None:
        """Check every sequence of a catalog (scans, points, poses, calib, times, frame names); exit 1 if any is bad."""
        from activelo_dist.data.catalog import read_catalog
        from activelo_dist.data.outputs import check_output, dataset_roots
        from activelo_dist.errors import ConfigError

        if scans not in ("all", "sample", "none"):
            raise ConfigError(f"--scans {scans!r}: expected all, sample or none")
        if out is not None:
            check_output(out, "activelo data validate", inputs=[catalog], force=force, roots=dataset_roots(catalog))
        _validate(read_catalog(catalog), str(catalog), point_columns, scans, strict, out)

    @data_app.command("inspect")
    def inspect(catalog: Path = typer.Argument(..., help="catalog.parquet or a folder of parquet shards")) -> None:
        """Summarise a catalog: sequences per split/group/weather, frames, length."""
        from activelo_dist.data.catalog import read_catalog, summarize_catalog

        typer.echo(summarize_catalog(read_catalog(catalog)))
