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


# a URI as it appears in a message: scheme:// and everything up to white space or a quote
_URI_TOKEN = re.compile(r"\b[A-Za-z][A-Za-z0-9+.\-]*://[^\s'\"<>]*")


def _uri_token(m: re.Match) -> str:
    """User info ends at the LAST '@' of the URI (a password may hold '/', '@', ':' or '%')."""
    tok = m.group(0)
    scheme, _, rest = tok.partition("://")
    at = rest.rfind("@")
    if at < 0:
        return tok
    info = rest[:at]
    if ":" not in info and "/" in info:  # an '@' in the path, no user info
        return tok
    user, colon, _pw = info.partition(":")
    return f"{scheme}://{user}:{MASK}@{rest[at + 1:]}" if colon else f"{scheme}://{MASK}@{rest[at + 1:]}"


def redact(text: object) -> str:
    """``text`` with credentials in URIs and secret ``key=value`` parameters masked."""
    s = str(text)
    if "@" in s:
        s = _URI_TOKEN.sub(_uri_token, s)
        s = _USERINFO.sub(_userinfo, s)
    if "=" in s:
        s = _SECRET_PARAM.sub(lambda m: m.group("key") + MASK, s)
    return s


class RedactingFormatter(logging.Formatter):
    """A logging formatter whose output (message and traceback) goes through ``redact``."""

    def format(self, record: logging.LogRecord) -> str:
        return redact(super().format(record))
