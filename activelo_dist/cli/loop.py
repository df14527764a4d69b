"""`activelo run` (the whole active loop) and `activelo compare` (Table I from the run folders)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, load

COMPARE_FILES = ("table.md", "table.json", "tidy.csv", "tidy.parquet")


def _say_pool_source(cfg) -> None:
    """Where the pool will come from, on the console (not only in run.log): building the preset's
    specs here logs its warning (the quickstart's procedural drives without KITTI poses) in this process."""
    from activelo_dist.data.catalog import catalog_exists

    if cfg.data.synth_preset and not catalog_exists(cfg.catalog_path()):
        from activelo_dist.data.synth.presets import build_preset

        try:
            build_preset(cfg.data.synth_preset, cfg.data.synth_seed, cfg.data.kitti_poses)
        except Exception:  # noqa: BLE001  the job itself reports a bad preset, with its one line
            pass


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @app.command("run")
    def run(
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
        strict: bool = typer.Option(False, "--strict", help="Fail at the first bad sequence instead of quarantining it."),
        verbose: bool = typer.Option(False, "--verbose", "-v", help="Show Ray's worker logs and every INFO line "
                                     "on the terminal instead of <experiment folder>/run.log."),
    ) -> None:
        """The whole job on local Ray: pool (generated if absent), ITSS, rounds of train/evaluate/score/select."""
        from activelo_dist.cli.console import QuietConsole, RunDisplay
        from activelo_dist.pipeline.progress import PROGRESS_FILE
        from activelo_dist.redact import redact

        cfg = load(config, overrides)
        if strict:
            cfg.data.strict = True
        exp_dir = cfg.experiment_dir()
        log_path = exp_dir / "run.log"
        table_text, compare_dir = "", exp_dir / "compare"
        from activelo_dist.pipeline import resume_info

        if resume_info.all_finished(cfg):  # a rerun says what it reuses
            typer.echo("all runs finished; printing the table")
        else:
            for line in resume_info.run_lines(cfg):
                typer.echo(line)
        _say_pool_source(cfg)
        interrupted = False
        with QuietConsole(log_path, verbose) as con:
            from activelo_dist.pipeline.job import run_active_loop

            display = RunDisplay(con, exp_dir / PROGRESS_FILE)
            try:
                summary = run_active_loop(cfg, on_wait=display.tick)
            except KeyboardInterrupt:
                interrupted = True
            if not interrupted:
                from activelo_dist.pipeline.compare import compare_runs

                con.status("Table I: reading the run folders", ("compare",))
                try:
                    from activelo_dist.data.outputs import claim_folder

                    claim_folder(compare_dir, "activelo run", files=COMPARE_FILES, accept=["activelo compare"])
                    table_text = compare_runs(exp_dir, compare_dir, cfg.compare, cfg.root_path() / "baselines",
                                              cfg.tracking.experiment)["table_text"]
                except Exception as exc:  # noqa: BLE001  the runs are done; a table problem must not hide them
                    logging.getLogger(__name__).warning("Table I not written: %s", exc)
        if interrupted:  # one line: what is saved, and the command that resumes (also in run.log)
            import sys

            line = resume_info.interrupted_line(cfg, sys.argv[1:])
            with open(log_path, "a", encoding="utf-8") as f:
                f.write(redact(line) + "\n")
            typer.echo(redact(line), err=True)
            raise typer.Exit(130)
        from activelo_dist.pipeline.reuse import reuse_summary

        for r in summary["runs"]:
            last = (r["rounds"] or [{}])[-1].get("metrics", {})
            drift = ", ".join(f"{k}={v:.3g}" for k, v in last.items() if k.startswith("avg/"))
            typer.echo(f"{r['strategy']}-s{r['seed']}: {len(r['selected'])} sequences "
                       f"({r['budget_pct']:.0f}% of pool), {r['costs']['sequence_epochs']} sequence-epochs; {drift}")
            if reused := reuse_summary(r["rounds"]):  # work another run computed (strategy.share_training)
                typer.echo(f"  {reused}")
        if table_text:
            typer.echo("")
            typer.echo(table_text.rstrip())
            typer.echo("")
        typer.echo(f"summary: {summary['summary_path']}")
        if table_text:
            typer.echo(f"Table I, analysis, per-sequence tables and plots: {compare_dir}")
        if not verbose:
            typer.echo(f"log (Ray workers, every step): {log_path}")
        if cfg.tracking.enabled:
            typer.echo(f"MLflow: {redact(cfg.mlflow_uri())} (experiment '{cfg.tracking.experiment}')")

    @app.command("compare")
    def compare(
        out: Path = typer.Option(..., "--out", "-o", help="Folder for table.md, table.json, tidy.csv/.parquet, PNGs."),
        runs: Path = typer.Option(None, "--runs", help="Folder of run folders (<strategy>-s<seed>/state.json); "
                                  "default: the experiment folder of the config, unless --experiment is given."),
        experiment: str = typer.Option("", "--experiment", "-e", help="Read the MLflow mirror of this experiment "
                                       "instead of run folders (group values only: no per-sequence analysis)."),
        baselines: Path = typer.Option(None, "--baselines", help="Folder of classical-baseline evaluation JSONs "
                                       "(default: <runs>/baselines, or <storage.root>/baselines for the default runs)."),
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
        tracking_uri: str = typer.Option("", help="MLflow URI for --experiment (default: the config's)."),
        force: bool = typer.Option(False, "--force", help="Write into a folder whose table.md/table.json "
                                   "`activelo compare` or `activelo run` did not write."),
        by_scene: bool = typer.Option(False, "--by-scene", help="Instead: evaluation JSONs side by side, by test "
                                      "group, by scene type and per sequence (by_scene.md/.json in --out)."),
        results: list[Path] = typer.Option(None, "--results", help="With --by-scene: evaluation JSONs (repeatable; "
                                           "default: the baselines' and each run's last evaluation)."),
        catalog: Path = typer.Option(None, "--catalog", help="With --by-scene: the catalog with the scene column "
                                     "(default: the one the first JSON names)."),
    ) -> None:
        """Table I, the per-sequence tables and the analysis fixed in the config's `compare` section."""
        from activelo_dist.data.outputs import claim_folder

        cfg = load(config, overrides)
        if by_scene:
            from activelo_dist.cli.by_scene import by_scene_command

            folder = runs if runs is not None else cfg.experiment_dir()
            base = baselines if baselines is not None else (
                folder / "baselines" if runs is not None else cfg.root_path() / "baselines")
            by_scene_command(out, list(results or []), catalog, folder, base, force)
            return
        claim_folder(out, "activelo compare", force=force, files=COMPARE_FILES, accept=["activelo run"])
        from activelo_dist.pipeline.compare import compare as from_mlflow
        from activelo_dist.pipeline.compare import compare_runs

        if experiment and runs is None:
            from activelo_dist.pipeline.preflight import mlflow_uri_source, require_mlflow

            # an unreachable server fails here in seconds, with one line (not minutes of retries)
            uri = require_mlflow(tracking_uri, "--tracking-uri") if tracking_uri else \
                require_mlflow(cfg.mlflow_uri(), mlflow_uri_source(cfg))
            res = from_mlflow(uri, experiment, out, cfg.compare)
        else:
            folder = runs if runs is not None else cfg.experiment_dir()
            base = baselines if baselines is not None else (
                folder / "baselines" if runs is not None else cfg.root_path() / "baselines")
            res = compare_runs(folder, out, cfg.compare, base, experiment or folder.name)
        typer.echo(res["text"])
        typer.echo(json.dumps({k: v for k, v in res.items() if k not in ("text", "table_text")}))
