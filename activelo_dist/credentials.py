"""MLflow credentials: user info in a tracking URI becomes MLflow's own client settings.

``http://user:password@host/`` is split once (``split_userinfo``): the password may hold ``/``,
``@``, ``:`` or ``%`` (the user info ends at the LAST ``@``; ``%XX`` escapes are decoded), the
URI every part of the package then uses is ``http://host/`` (so it can be printed, logged and
stored), and the credentials go to ``MLFLOW_TRACKING_USERNAME`` / ``MLFLOW_TRACKING_PASSWORD`` (a
bare ``token@host`` to ``MLFLOW_TRACKING_TOKEN``) in this process's environment, which MLflow's
client, the preflight probe and the Ray workers started from this process read. Credentials
already in the environment win. MLflow's HTTP retries are bounded (``HTTP_ENV``) so an unreachable
server fails in seconds, not minutes. Pure Python, no dependencies.
"""

from __future__ import annotations

import os
from urllib.parse import unquote

# MLflow's defaults retry an unreachable server for ~4 minutes (7 retries, backoff 2 s, 120 s timeout).
HTTP_ENV = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "1", "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
            "MLFLOW_HTTP_REQUEST_TIMEOUT": "15"}


def split_userinfo(uri: str) -> tuple[str, str | None, str | None]:
    """``(uri without user info, user, password)``; ``(uri, None, None)`` when it has none. A bare
    ``scheme://token@host`` gives ``(…, token, None)``."""
    scheme, sep, rest = uri.partition("://")
    if not sep:
        return uri, None, None
    at = rest.rfind("@")
    if at < 0:
        return uri, None, None
    info = rest[:at]
    if ":" not in info and "/" in info:  # http://host/path@x: an "@" in the path, no user info
        return uri, None, None
    user, colon, pw = info.partition(":")
    return f"{scheme}://{rest[at + 1:]}", unquote(user), (unquote(pw) if colon else None)


def use_uri(uri: str) -> str:
    """The tracking URI without user info; its credentials (if any) and bounded HTTP retries set in
    ``os.environ`` for MLflow. Idempotent."""
    if not uri.startswith(("http://", "https://")):
        return uri
    for k, v in HTTP_ENV.items():
        os.environ.setdefault(k, v)
    clean, user, pw = split_userinfo(uri)
    if user is None:
        return uri
    if pw is None:
        os.environ.setdefault("MLFLOW_TRACKING_TOKEN", user)
    elif not os.environ.get("MLFLOW_TRACKING_USERNAME"):
        os.environ["MLFLOW_TRACKING_USERNAME"] = user
        os.environ["MLFLOW_TRACKING_PASSWORD"] = pw
    return clean
