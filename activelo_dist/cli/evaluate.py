"""`activelo evaluate` (a trained net) and `activelo baseline` (classical registration)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, VerboseOpt, load, quiet

if TYPE_CHECKING:  # the CLI imports the config (pydantic, yaml) only when a command runs
    from activelo_dist.config import Config

METHODS_HELP = "icp-po2po, icp-po2pl, kiss-icp, vgicp"


def _outputs(cfg: Config, out: Path | None, poses_out: Path | None, label: str) -> tuple[Path, Path]:
    """JSON path (default ``<storage.root>/evaluation/<label>.json``) and the pose folder beside it."""
    import re

    if out is None:
        out = cfg.root_path() / "evaluation" / (re.sub(r"[^A-Za-z0-9_.-]+", "_", label) + ".json")
    out = Path(out)
    if poses_out is None:
        poses_out = out.with_name(out.stem + "_poses")
    return out, Path(poses_out)


def _check_outputs(out: Path, poses_dir: Path, command: str, inputs: list, force: bool) -> None:
    """Before any work: --out not an input, not a foreign file (without --force), its folder writable;
    neither --out nor --poses-out inside a dataset root of the catalog (even with --force);
    --poses-out a writable folder."""
    from activelo_dist.data.outputs import check_output, check_output_dir, dataset_roots

    roots = dataset_roots(inputs[0])
    check_output(out, command, inputs=inputs, force=force, roots=roots)
    check_output_dir(poses_dir, "--poses-out", roots)


def _finish(cfg: Config, result: dict, out: Path, command: str) -> None:
    from activelo_dist.errors import DataError
    from activelo_dist.pipeline.evaluate import plot_trajectories, render_table, write_result

    if cfg.evaluation.plots:
        result["plots"] = [str(p) for p in plot_trajectories(result, out.with_name(out.stem + "_plots"))]
    write_result(result, out, command)
    typer.echo(render_table(result))
    failed = {sid: s["error"] for sid, s in result["sequences"].items() if s.get("error")}
    for sid, why in failed.items():
        typer.echo(f"failed: {sid}: {why}", err=True)
    typer.echo(f"\nwrote {out} and pose files to {result['poses_dir']}")
    if failed and len(failed) == len(result["sequences"]):
        raise DataError(f"every sequence failed ({len(failed)}); see the lines above and {out}")


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @app.command("evaluate")
    def evaluate(
        checkpoint: Path = typer.Option(..., "--checkpoint", help="Model checkpoint (from `activelo train`)."),
        catalog: Path = typer.Option(None, "--catalog", help="catalog.parquet (default: data.catalog)."),
        split: str = typer.Option(None, "--split", help="Split to evaluate (default: evaluation.split)."),
        out: Path = typer.Option(None, "--out", help="Result JSON (default <storage.root>/evaluation/…)."),
        poses_out: Path = typer.Option(None, "--poses-out", help="Folder for the KITTI pose files "
                                       "(default: <out stem>_poses beside the JSON)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing --out this command did not write."),
        verbose: bool = VerboseOpt,
        config: list[Path] = ConfigOpt,
        set_: list[str] = SetOpt,
    ) -> None:
        """KITTI drift (t_rel %, r_rel °/100 m) and per-pair RPE of a trained net, per sequence and group."""
        from activelo_dist.pipeline.evaluate import checkpoint_predictor, evaluate_predictor

        cfg = load(config, set_)
        predictor = checkpoint_predictor(cfg, checkpoint)
        out_json, poses_dir = _outputs(cfg, out, poses_out, predictor.label)
        catalog_path = catalog or cfg.catalog_path()
        _check_outputs(out_json, poses_dir, "activelo evaluate", [catalog_path, checkpoint], force)
        with quiet(cfg.root_path(), "evaluate", verbose, f"evaluate {predictor.label}: predict every sequence"):
            result = evaluate_predictor(cfg, predictor, catalog_path, split or cfg.evaluation.split,
                                        poses_dir=poses_dir)
        _finish(cfg, result, out_json, "activelo evaluate")

    @app.command("baseline")
    def baseline(
        method: str = typer.Option(..., "--method", help=f"Classical odometry: {METHODS_HELP}."),
        catalog: Path = typer.Option(None, "--catalog", help="catalog.parquet (default: data.catalog)."),
        split: str = typer.Option(None, "--split", help="Split to evaluate (default: every sequence)."),
        out: Path = typer.Option(None, "--out", help="Result JSON (default <storage.root>/evaluation/<method>.json)."),
        poses_out: Path = typer.Option(None, "--poses-out", help="Folder for the KITTI pose files "
                                       "(default: <out stem>_poses beside the JSON)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing --out this command did not write."),
        verbose: bool = VerboseOpt,
        config: list[Path] = ConfigOpt,
        set_: list[str] = SetOpt,
    ) -> None:
        """Evaluate a classical registration baseline like `evaluate` (same table and JSON)."""
        from activelo_dist.data.baselines import check_method
        from activelo_dist.pipeline.evaluate import baseline_predictor, evaluate_predictor

        check_method(method)
        cfg = load(config, set_)
        out_json, poses_dir = _outputs(cfg, out, poses_out, method)
        catalog_path = catalog or cfg.catalog_path()
        _check_outputs(out_json, poses_dir, "activelo baseline", [catalog_path], force)
        with quiet(cfg.root_path(), "baseline", verbose, f"baseline {method}: register every sequence"):
            result = evaluate_predictor(cfg, baseline_predictor(cfg, method), catalog_path, split,
                                        poses_dir=poses_dir)
        _finish(cfg, result, out_json, "activelo baseline")
