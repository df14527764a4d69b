"""`activelo data synth|preview`: generate a synthetic pool, look at its scans."""

from __future__ import annotations

from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, VerboseOpt, load, quiet


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @data_app.command("synth")
    def synth(
        out: Path = typer.Option(..., "--out", "-o", help="Pool root to write (KITTI layout + catalog.parquet)."),
        preset: str = typer.Option(None, "--preset", "-p",
                                   help="tiny | quickstart | benchmark (default: data.synth_preset)."),
        seed: int = typer.Option(None, "--seed", help="Pool seed (default: data.synth_seed)."),
        workers: int = typer.Option(2, "--workers", "-w", help="Sequences generated at once (one CPU each)."),
        kitti_poses: Path = typer.Option(None, "--kitti-poses",
                                         help="KITTI poses folder (00.txt…10.txt) for presets replaying KITTI "
                                              "(default: data.kitti_poses)."),
        no_ray: bool = typer.Option(False, "--no-ray", help="Generate in this process, without Ray."),
        only: list[str] = typer.Option(None, "--only", help="Only these splits (pool, test, val) or sequence ids "
                                       "of the preset (repeatable); the catalog lists just them."),
        force: bool = typer.Option(False, "--force", help="Write into an existing folder holding files "
                                   "`activelo data synth` did not write."),
        verbose: bool = VerboseOpt,
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
    ) -> None:
        """Generate a synthetic adverse-weather pool and its catalog (skips sequences already complete)."""
        import time

        from activelo_dist.data.catalog import read_catalog, summarize_catalog
        from activelo_dist.data.outputs import claim_folder, written_by
        from activelo_dist.pipeline.synth_job import generate_pool

        cfg = load(config, overrides)
        # a pool generated before folders were stamped: its catalog carries the generator's stamp
        earlier_pool = written_by(Path(out) / "catalog.parquet") == "activelo"
        claim_folder(out, "activelo data synth", force=force or earlier_pool, accept=["activelo run"])
        t0 = time.perf_counter()
        name = preset or cfg.data.synth_preset
        with quiet(out, "synth", verbose, f"synth: generating the '{name}' pool into {out}") as con:
            path = generate_pool(
                preset or cfg.data.synth_preset,
                out,
                seed=cfg.data.synth_seed if seed is None else seed,
                workers=workers,
                kitti_poses=str(kitti_poses) if kitti_poses is not None else cfg.data.kitti_poses,
                progress=con.feed(),
                ray_cfg=cfg.ray.model_copy(update={"num_cpus": max(1, workers)}) if not cfg.ray.address else cfg.ray,
                in_process=no_ray,
                only=list(only or []),
            )
        typer.echo(summarize_catalog(read_catalog(path)))
        typer.echo(f"wrote {path} in {time.perf_counter() - t0:.1f} s")

    @data_app.command("preview")
    def preview(
        root: Path = typer.Argument(..., help="KITTI-layout root (e.g. a synthetic pool)."),
        sequence: str = typer.Option(..., "--sequence", "-s", help="Sequence id."),
        frames: str = typer.Option("", "--frames", help="Comma-separated frame numbers (default: first and middle scan)."),
        out: Path = typer.Option(..., "--out", "-o", help="Folder for the PNGs."),
        extent: float = typer.Option(50.0, "--extent", help="Half-width of the top-down view (m)."),
        force: bool = typer.Option(False, "--force", help="Write into an existing folder holding files "
                                   "`activelo data preview` did not write."),
    ) -> None:
        """Render scans to PNG: top-down view (by class for synthetic data) and range image."""
        from activelo_dist.data.outputs import check_not_dataset, claim_folder
        from activelo_dist.data.synth.preview import render_preview
        from activelo_dist.errors import ConfigError

        check_not_dataset(out, [root])
        claim_folder(out, "activelo data preview", force=force)

        try:
            frame_list = [int(f) for f in frames.split(",") if f.strip()] if frames else None
        except ValueError:
            raise ConfigError(f"--frames {frames!r}: expected comma-separated integers, e.g. 0,5") from None
        for p in render_preview(root, sequence, frame_list, out, extent_m=extent):
            typer.echo(str(p))
