"""Credentials never shown: ``user:password@`` in URIs and secret query parameters are masked.

``redact(text)`` is applied to every error line the CLI prints, every log record the CLI's handler
formats, preflight messages and the MLflow parameters (``config.flat_params``). Pure Python, no
dependencies, so every layer may use it.
"""

from __future__ import annotations

import logging
import re

MASK = "***"
# scheme://user:password@host -> scheme://user:***@host (a bare scheme://token@host -> scheme://***@host)
_USERINFO = re.compile(r"(?P<scheme>\b[A-Za-z][A-Za-z0-9+.\-]*://)(?P<user>[^/\s:@]*)(?::(?P<pw>[^/\s@]*))?@")
# ?token=…, &password=…, access_key=… (query strings, key=value lists)
_SECRET_PARAM = re.compile(r"(?P<key>\b(?:password|passwd|pwd|token|secret|access_key|secret_key|api_key|apikey)=)"
                           r"(?P<val>[^&\s;,'\"]+)", re.IGNORECASE)


def _userinfo(m: re.Match) -> str:
    if m.group("pw") is None:  # scheme://token@host: the whole userinfo may be the secret
        return f"{m.group('scheme')}{MASK}@" if m.group("user") else m.group(0)
    return f"{m.group('scheme')}{m.group('user')}:{MASK}@"


def redact(text: object) -> str:
    """``text`` with credentials in URIs and secret ``key=value`` parameters masked."""
    s = str(text)
    if "@" in s:
        s = _USERINFO.sub(_userinfo, s)
    if "=" in s:
        s = _SECRET_PARAM.sub(lambda m: m.group("key") + MASK, s)
    return s


class RedactingFormatter(logging.Formatter):
    """A logging formatter whose output (message and traceback) goes through ``redact``."""

    def format(self, record: logging.LogRecord) -> str:
        return redact(super().format(record))
