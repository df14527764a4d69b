"""`activelo` command line. Heavy imports (ray, torch, open3d, mlflow) live inside commands."""

from __future__ import annotations

import importlib
import logging
import sys

import typer

from activelo_dist.errors import ActiveLOError

app = typer.Typer(
    help="activelo-dist: active training set selection (ITSS + AIS) for deep LiDAR odometry on Ray.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
data_app = typer.Typer(help="Pool data: catalog, inspect, synthesise, preview.", no_args_is_help=True)
app.add_typer(data_app, name="data")

# Each module defines register(app, data_app). Missing modules (work in progress) are skipped.
_COMMAND_MODULES = [
    "activelo_dist.cli.data",
    "activelo_dist.cli.synth",
    "activelo_dist.cli.itss",
    "activelo_dist.cli.train",
    "activelo_dist.cli.evaluate",
    "activelo_dist.cli.loop",
]

for _name in _COMMAND_MODULES:
    try:
        _mod = importlib.import_module(_name)
    except ModuleNotFoundError as _exc:
        if _exc.name != _name:
            raise
        continue
    _mod.register(app, data_app)


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        app()
    except ActiveLOError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(1)
