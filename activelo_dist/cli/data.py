"""`activelo data catalog|validate|inspect|import|trajectories`."""

from __future__ import annotations

from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, load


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
    def inspect(
        catalog: Path = typer.Argument(..., help="catalog.parquet or a folder of parquet shards"),
        stats: bool = typer.Option(False, "--stats", help="Per split/group figures instead (m/frame, points, snow "
                                   "and moving-object shares, scenes, bytes, KITTI segments); last line JSON."),
    ) -> None:
        """Summarise a catalog: sequences per split/group/weather, frames, length."""
        from activelo_dist.data.catalog import read_catalog, summarize_catalog

        if stats:
            import json

            from activelo_dist.data.catalog_stats import catalog_stats, stats_flat, stats_markdown

            groups = catalog_stats(read_catalog(catalog))
            typer.echo(stats_markdown(groups))
            typer.echo(json.dumps(stats_flat(groups)))
            return
        typer.echo(summarize_catalog(read_catalog(catalog)))

    @data_app.command("import")
    def import_cmd(
        sources: list[Path] = typer.Argument(..., help="ROS 1 .bag files, ROS 2 bag folders (sqlite3 or MCAP), "
                                             ".mcap files, folders of .pcd / .ply / KITTI .bin scans."),
        out: Path = typer.Option(..., "--out", "-o", help="KITTI-layout root to write (sequences/, poses/, "
                                 "catalog.parquet); re-runs skip sources already imported."),
        topic: str = typer.Option("", "--topic", help="PointCloud2 topic (default: the bag's only one)."),
        pose_topic: str = typer.Option("", "--pose-topic", help="nav_msgs/Odometry, PoseStamped or TransformStamped "
                                       "topic imported as the poses (pose_source = topic)."),
        segment_s: float = typer.Option(0.0, "--segment-s", help="Cut a drive into sequences of this many seconds."),
        segment_frames: int = typer.Option(0, "--segment-frames", help="Cut a drive into sequences of this many scans."),
        split: str = typer.Option("pool", "--split", help="Split recorded in the catalog: pool or test."),
        domain: str = typer.Option("general", "--domain", help="Domain recorded in the catalog (general, snowy, …)."),
        weather: str = typer.Option("clear", "--weather", help="Weather recorded in the catalog."),
        rate_hz: float = typer.Option(10.0, "--rate-hz", help="Scan rate of folders without times.txt or stamped names."),
        no_ray: bool = typer.Option(False, "--no-ray", help="Import in this process, without Ray."),
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
    ) -> None:
        """Import recorded drives into the KITTI layout, one Ray task per source; one line per source."""
        from activelo_dist.data.catalog import read_catalog, summarize_catalog
        from activelo_dist.data.importer import ImportOptions
        from activelo_dist.errors import DataError
        from activelo_dist.pipeline.import_job import import_drives

        cfg = load(config, overrides)
        opts = ImportOptions(topic=topic, pose_topic=pose_topic, segment_s=segment_s, segment_frames=segment_frames,
                             split=split, domain=domain, weather=weather, rate_hz=rate_hz)
        summaries, catalog = import_drives([str(s) for s in sources], out, opts, use_ray=not no_ray, ray_cfg=cfg.ray,
                                           on_summary=lambda s: typer.echo(s.line()))
        if catalog is not None:
            typer.echo(summarize_catalog(read_catalog(catalog)))
            typer.echo(f"wrote {catalog}")
        failed = [s for s in summaries if s.status == "failed"]
        if failed:
            raise DataError(f"{len(failed)} of {len(summaries)} source(s) failed (lines above); "
                            "complete sequences were kept, a re-run imports the rest")

    @data_app.command("trajectories")
    def trajectories_cmd(
        catalog: Path = typer.Argument(..., help="catalog.parquet (e.g. the one `data import` wrote)"),
        method: str = typer.Option("kiss-icp", "--method", "-m", help="kiss-icp or net."),
        checkpoint: Path = typer.Option(None, "--checkpoint", help="Checkpoint of the net (--method net)."),
        out: Path = typer.Option(None, "--out", "-o", help="Write the updated catalog here (default: in place)."),
        all_sequences: bool = typer.Option(False, "--all", help="Also sequences with ground truth (kept; the estimate "
                                           "goes beside it)."),
        no_ray: bool = typer.Option(False, "--no-ray", help="Estimate in this process, without Ray."),
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
    ) -> None:
        """Estimate the trajectory of each sequence without poses (poses_est/<method>/<id>.txt, one Ray task each)."""
        from activelo_dist.errors import DataError
        from activelo_dist.pipeline.trajectories_job import estimate_trajectories

        cfg = load(config, overrides)

        def line(r: dict) -> None:
            typer.echo(f"FAILED {r['error']}" if r["error"] else
                       f"{r['sequence_id']}: {r['n_frames']} frames, {r['length_m']:.1f} m, {r['seconds']:.1f} s -> {r['path']}")

        res = estimate_trajectories(cfg, catalog, method, checkpoint, out_catalog=out, all_sequences=all_sequences,
                                    use_ray=not no_ray, on_result=line)
        fps = res["frames_per_s_per_actor"]
        typer.echo(f"{res['n_estimated']} trajectories estimated ({method}), {res['n_failed']} failed, "
                   f"{res['n_skipped']} with poses already; {res['frames']} frames in {res['wall_seconds']:.1f} s"
                   + (f" ({fps:.1f} frames/s per actor)" if fps else "") + f"; catalog {res['catalog']}")
        if res["n_failed"]:
            raise DataError(f"{catalog}: {res['n_failed']} sequence(s) without a trajectory (lines above)")

