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

# Each module defines register(app, data_app). A module that fails to import is an error: a
# command silently missing from `activelo --help` is worse than a traceback.
_COMMAND_MODULES = [
    "activelo_dist.cli.data",
    "activelo_dist.cli.synth",
    "activelo_dist.cli.itss",
    "activelo_dist.cli.train",
    "activelo_dist.cli.evaluate",
    "activelo_dist.cli.loop",
]

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app, data_app)


def _oserror_line(exc: OSError) -> str:
    """``PermissionError: [Errno 13] …: 'x'`` → ``x: permission denied``: the file and what was wrong."""
    name = exc.filename if exc.filename is not None else ""
    what = exc.strerror.lower() if exc.strerror else str(exc)
    return f"{name}: {what}" if name else what


def main() -> None:
    from activelo_dist.redact import RedactingFormatter, redact

    handler = logging.StreamHandler()
    handler.setFormatter(RedactingFormatter("%(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=logging.INFO, handlers=[handler])
    try:
        app()
    except ActiveLOError as exc:
        cause = getattr(exc, "cause", None)  # a RayTaskError: the error raised inside the task/actor
        typer.echo(f"error: {redact(cause if isinstance(cause, ActiveLOError) else exc)}", err=True)
        sys.exit(1)
    except OSError as exc:  # permission denied, a directory where a file was expected, disk full, …
        typer.echo(f"error: {redact(_oserror_line(exc))}", err=True)
        sys.exit(1)
    except UnicodeError as exc:
        typer.echo(f"error: {redact(' '.join(str(exc).split()))} (a file is not UTF-8 text)", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except Exception:  # a bug: keep the traceback, without credentials
        import traceback

        typer.echo(redact(traceback.format_exc()).rstrip(), err=True)
        sys.exit(1)
