"""`activelo data catalog|inspect`."""

from __future__ import annotations

from pathlib import Path

import typer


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

        table = build_catalog(kitti_root, split=split, domain=domain, weather=weather, group=group,
                              point_columns=point_columns)
        if shard_rows > 0:
            write_catalog_shards(table, out, shard_rows)
        else:
            write_catalog(table, out)
        typer.echo(summarize_catalog(table))
        typer.echo(f"wrote {out}")

    @data_app.command("inspect")
    def inspect(catalog: Path = typer.Argument(..., help="catalog.parquet or a folder of parquet shards")) -> None:
        """Summarise a catalog: sequences per split/group/weather, frames, length."""
        from activelo_dist.data.catalog import read_catalog, summarize_catalog

        typer.echo(summarize_catalog(read_catalog(catalog)))
