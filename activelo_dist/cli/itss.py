"""`activelo itss`: initial training set selection (ITSS) over a catalog's general-domain pool."""

from __future__ import annotations

from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, VerboseOpt, load, quiet


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @app.command("itss")
    def itss(
        catalog: Path = typer.Option(None, "--catalog", help="catalog.parquet (default: data.catalog / <root>/pool/catalog.parquet)."),
        u: int = typer.Option(None, "--u", help="Number of sequences to select (default itss.u)."),
        out: Path = typer.Option(..., "--out", "-o", help="SELECTION.json to write."),
        local: bool = typer.Option(False, "--local", help="Compute features in this process instead of Ray Data."),
        force: bool = typer.Option(False, "--force", help="Replace an existing --out that `activelo itss` did not write."),
        verbose: bool = VerboseOpt,
        config: list[Path] = ConfigOpt,
        set_: list[str] = SetOpt,
    ) -> None:
        """Compute (or reuse) ITSS features, select u sequences (Eq. 10), write JSON, log to MLflow."""
        from activelo_dist.data.outputs import check_output, dataset_roots
        from activelo_dist.pipeline.itss import run_itss
        from activelo_dist.pipeline.preflight import preflight

        cfg = load(config, set_)
        catalog_path = catalog or cfg.catalog_path()
        roots = dataset_roots(catalog_path)
        check_output(out, "activelo itss", inputs=[catalog_path], force=force, roots=roots)
        if cfg.itss.features_cache == "":  # features.parquet goes beside --out
            check_output(out.parent / "features.parquet", "activelo itss", inputs=[catalog_path], force=force,
                         what="features cache", roots=roots)
        preflight(cfg)
        with quiet(cfg.root_path(), "itss", verbose, "itss: features per sequence, then the exact selection"):
            res = run_itss(cfg, catalog_path, u, out, use_ray=not local)
        gap = f", gap {res.gap:.2e}" if res.gap is not None else ""
        typer.echo(f"selected {res.selected} (objective {res.objective:.4f}, {res.status}{gap}) "
                   f"from {res.pool_size} sequences; excluded {len(res.excluded)}")
        typer.echo(f"s_o intervals {res.intervals['s_o']['ranges']}; v_mean intervals {res.intervals['v_mean']['ranges']}")
        typer.echo(f"wrote {out} and {res.features_path}")
