"""Options shared by commands."""

from __future__ import annotations

from pathlib import Path

import typer

ConfigOpt = typer.Option(None, "--config", "-c", help="YAML config file(s); later files win.")
SetOpt = typer.Option(None, "--set", help="Override: section.key=value (repeatable).")


def load(config: list[Path] | None, overrides: list[str] | None):
    from activelo_dist.config import load_config

    return load_config(list(config or []), list(overrides or []))

VerboseOpt = typer.Option(False, "--verbose", "-v", help="Show Ray's worker logs and INFO lines on the terminal "
                          "(otherwise they go to <storage.root>/logs/<command>.log).")


def quiet(folder: Path, command: str, verbose: bool, status: str = ""):
    """A ``QuietConsole`` logging to ``<folder>/logs/<command>.log``, showing ``status`` as its progress line."""
    from activelo_dist.cli.console import QuietConsole

    con = QuietConsole(Path(folder) / "logs" / f"{command}.log", verbose)
    con.initial_status = status
    return con
