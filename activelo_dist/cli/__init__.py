"""`activelo` command line. Heavy imports (ray, torch, open3d, mlflow) live inside commands."""

from __future__ import annotations

import importlib
import logging
import sys

import typer

from activelo_dist.errors import ActiveLOError
from activelo_dist.pipeline.entry import error_line

app = typer.Typer(
    help="activelo-dist: active training set selection (ITSS + AIS) for deep LiDAR odometry on Ray.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
data_app = typer.Typer(help="Pool data: catalog, inspect, synthesise, preview.", no_args_is_help=True)
app.add_typer(data_app, name="data")

# Each module defines register(app, data_app). A module that fails to import is an error: a
# command silently missing from `activelo --help` is worse than a traceback.
_COMMAND_MODULES = [
    "activelo_dist.cli.data",
    "activelo_dist.cli.synth",
    "activelo_dist.cli.itss",
    "activelo_dist.cli.train",
    "activelo_dist.cli.evaluate",
    "activelo_dist.cli.loop",
    "activelo_dist.cli.odometry",
]

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app, data_app)


def main() -> None:
    from activelo_dist.redact import RedactingFormatter, redact

    handler = logging.StreamHandler()
    handler.setFormatter(RedactingFormatter("%(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=logging.INFO, handlers=[handler])
    try:
        app()
    except (ActiveLOError, OSError, UnicodeError) as exc:  # known failures: one line (entry.error_line)
        typer.echo(error_line(exc), err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except Exception:  # a bug: keep the traceback, without credentials
        import traceback

        typer.echo(redact(traceback.format_exc()).rstrip(), err=True)
        sys.exit(1)
