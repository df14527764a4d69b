"""`activelo train`: train the odometry net on selected sequences with Ray Train."""

from __future__ import annotations

from pathlib import Path

import typer

from activelo_dist.cli.common import ConfigOpt, SetOpt, VerboseOpt, load, quiet
from activelo_dist.errors import ConfigError


def register(app: typer.Typer, data_app: typer.Typer) -> None:
    @app.command("train")
    def train(
        catalog: Path = typer.Option(None, "--catalog", help="catalog.parquet (default: data.catalog)."),
        sequences: str = typer.Option("", "--sequences", "-s",
                                      help="Comma-separated sequence ids (default: every pool sequence)."),
        epochs: int = typer.Option(..., "--epochs", "-e", help="Epochs to train (added to --init's global epoch)."),
        init: Path = typer.Option(None, "--init", help="Checkpoint to continue (weights, optimizer, global epoch)."),
        name: str = typer.Option("", "--name", help="Ray Train run name; the same name resumes that run "
                                                    "(default: train-<sequences hash>-e<target epoch>)."),
        verbose: bool = VerboseOpt,
        config: list[Path] = ConfigOpt,
        set_: list[str] = SetOpt,
    ) -> None:
        """Train (DDP over train.num_workers) and print the checkpoint directory it wrote."""
        from activelo_dist.names import name_problem
        from activelo_dist.pipeline.entry import training_ids, training_run_name
        from activelo_dist.pipeline.lock import hold_root, release_root
        from activelo_dist.pipeline.preflight import preflight
        from activelo_dist.pipeline.train import train_model

        if name and name_problem(name):
            raise ConfigError(f"--name {name_problem(name)}")
        cfg = load(config, set_)
        preflight(cfg)  # storage writable, tracking server reachable: fails in seconds, before any work
        hold_root(cfg.root_path(), "activelo train")  # one writer per storage root
        catalog_path = Path(catalog) if catalog else cfg.catalog_path()
        ids = training_ids(catalog_path, sequences)
        if epochs < 1:
            raise ConfigError(f"--epochs must be >= 1, got {epochs}")
        name = name or training_run_name(ids, init, epochs)
        with quiet(cfg.root_path(), "train", verbose,
                   f"train: {len(ids)} sequences, {epochs} epochs on {cfg.train.num_workers} Ray Train worker(s)"):
            res = train_model(cfg, catalog_path, ids, epochs, str(init) if init else None, run_name=name)
        release_root(cfg.root_path())
        last = res.history[-1] if res.history else {}
        extra = "".join(f", {k} {last[k]:.3f}" for k in ("t_err_m", "r_err_deg") if k in last)
        typer.echo(
            f"trained {len(ids)} sequences ({res.pairs} pairs) to global epoch {res.global_epoch} "
            f"in {res.wall_s:.1f} s: loss {res.loss:.4f}{extra}"
        )
        typer.echo(res.checkpoint)
