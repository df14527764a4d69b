"""`activelo odometry`: a trained net as odometry over one drive (poses, plot, optional map)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, load


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @app.command("odometry")
    def odometry(
        source: Path = typer.Argument(..., help="A KITTI-layout sequence folder (<root>/sequences/<id>), a KITTI "
                                      "root or a catalog.parquet with --sequence."),
        checkpoint: Path = typer.Option(..., "--checkpoint", help="Model checkpoint (from `activelo train`)."),
        out: Path = typer.Option(..., "--out", help="Output folder: poses_kitti.txt, poses_tum.txt, trajectory.png, "
                                 "summary.json (map.ply with --map)."),
        mode: str = typer.Option(None, "--mode", help="local_map (default) or frame_to_frame."),
        sequence: str = typer.Option(None, "--sequence", help="Sequence id, for a KITTI root or a catalog."),
        write_map: bool = typer.Option(False, "--map", help="Also write the final local map as map.ply."),
        config: list[Path] = ConfigOpt,
        set_: list[str] = SetOpt,
    ) -> None:
        """Run a trained net as LiDAR odometry on one drive; t_rel / r_rel where ground truth exists."""
        from activelo_dist.errors import DataError
        from activelo_dist.pipeline.odometry import MODES, run_odometry

        cfg = load(config, set_)
        mode = mode or "local_map"
        if mode not in MODES:
            raise DataError(f"--mode must be one of {', '.join(MODES)}, got {mode!r}")
        tty = sys.stderr.isatty()
        cr = "\r" if tty else ""

        def progress(i: int, n: int, seconds: float) -> None:
            if tty or i == n or i % 50 == 0:
                typer.echo(f"{cr}odometry ({mode}): {i}/{n} scans, {i / max(seconds, 1e-9):.1f} frames/s",
                           err=True, nl=not tty or i == n)

        s = run_odometry(checkpoint, source, out, mode, sequence, cfg.model.local_map.model_dump(),
                         cfg.data.point_columns, write_map, progress)
        parts = ", ".join(f"{k} {v:.1f}" for k, v in s["ms_per_scan"].items())
        typer.echo(f"{s['sequence_id']}: {s['n_scans']} scans in {s['seconds']:.1f} s ({s['frames_per_s']:.1f} frames/s; "
                   f"ms per scan: {parts})")
        m = s.get("metrics")
        if m:
            def f(v, nd=2):
                return "n/a" if v is None else f"{v:.{nd}f}"

            typer.echo(f"ground truth: t_rel {f(m.get('t_rel'))} %  r_rel {f(m.get('r_rel'))} °/100 m  "
                       f"(segments {m.get('n_segments', 0)}; t_rel needs >= 100 m)  "
                       f"RPE {f(m.get('rpe_t'), 3)} m / {f(m.get('rpe_r'), 3)} ° per pair")
        else:
            typer.echo("no ground truth: no metrics")
        typer.echo("wrote " + ", ".join(s["files"].values()))
