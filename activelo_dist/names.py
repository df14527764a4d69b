"""Names that become folder or file names (experiment names, training run names) are checked like
sequence ids: letters, digits, ``_ - + .``, no path separator, no ``..``, at most 128 characters.
Pure Python, so every layer may use it."""

from __future__ import annotations

import re

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}$")
RULE = "letters, digits, '_', '-', '+', '.'; no path separators, no '..', at most 128 characters"


def name_problem(name: str) -> str | None:
    """Why ``name`` cannot be a folder name, or None."""
    s = str(name)
    if not _NAME_RE.match(s) or ".." in s:
        return f"{s!r} is not allowed as a name that becomes a folder ({RULE})"
    return None
