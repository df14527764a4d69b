"""`activelo run` (the whole active loop) and `activelo compare` (Table I from MLflow)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, load


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @app.command("run")
    def run(
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
        strict: bool = typer.Option(False, "--strict", help="Fail at the first bad sequence instead of quarantining it."),
    ) -> None:
        """The whole job on local Ray: pool (generated if absent), ITSS, rounds of train/evaluate/score/select."""
        cfg = load(config, overrides)
        if strict:
            cfg.data.strict = True
        from activelo_dist.pipeline.driver import run_active_loop

        summary = run_active_loop(cfg)
        for r in summary["runs"]:
            last = (r["rounds"] or [{}])[-1].get("metrics", {})
            drift = ", ".join(f"{k}={v:.3g}" for k, v in last.items() if k.startswith("avg/"))
            typer.echo(f"{r['strategy']}-s{r['seed']}: {len(r['selected'])} sequences "
                       f"({r['budget_pct']:.0f}% of pool), {r['costs']['sequence_epochs']} sequence-epochs; {drift}")
        typer.echo(f"summary: {summary['summary_path']}")
        typer.echo(f"MLflow: {cfg.mlflow_uri()} (experiment '{cfg.tracking.experiment}'); "
                   f"compare with: activelo compare --experiment {cfg.tracking.experiment} "
                   f"--config {' --config '.join(map(str, config or []))} --out <dir>")

    @app.command("compare")
    def compare(
        experiment: str = typer.Option(..., "--experiment", "-e", help="MLflow experiment (tracking.experiment)."),
        out: Path = typer.Option(..., "--out", "-o", help="Folder for table.md, table.json and PNG plots."),
        config: list[Path] = ConfigOpt,
        overrides: list[str] = SetOpt,
        tracking_uri: str = typer.Option("", help="MLflow URI (default: the config's)."),
    ) -> None:
        """Table-I-style comparison of the strategies of one experiment, read back from MLflow."""
        cfg = load(config, overrides)
        from activelo_dist.pipeline.compare import compare as do_compare

        res = do_compare(tracking_uri or cfg.mlflow_uri(), experiment, out)
        typer.echo(res["text"])
        typer.echo(json.dumps({k: v for k, v in res.items() if k != "text"}))
