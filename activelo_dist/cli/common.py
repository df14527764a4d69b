"""Options shared by commands."""

from __future__ import annotations

from pathlib import Path

import typer

ConfigOpt = typer.Option(None, "--config", "-c", help="YAML config file(s); later files win.")
SetOpt = typer.Option(None, "--set", help="Override: section.key=value (repeatable).")


def load(config: list[Path] | None, overrides: list[str] | None):
    from activelo_dist.config import load_config

    return load_config(list(config or []), list(overrides or []))
