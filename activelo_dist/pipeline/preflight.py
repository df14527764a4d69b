"""Preflight: fail at start, not hours later, when storage or tracking is unusable.

``preflight(cfg)`` checks that

1. ``storage.root`` is writable: a local path (or NFS/PVC mount) gets a probe file
   ``<root>/.preflight-<pid>`` written and removed; an ``s3://``/``gs://``/… URI goes through
   ``pyarrow.fs.FileSystem.from_uri`` with ``create_dir`` + ``open_output_stream``;
2. the MLflow tracking URI (``cfg.mlflow_uri()``) answers: ``http(s)://`` gets a GET of
   ``/health`` (then ``/api/2.0/mlflow/experiments/search`` where /health is absent) with a
   5 s timeout; ``sqlite:///…`` needs a writable parent folder, ``file://…`` (or a bare path)
   a writable folder. Other schemes are left to MLflow.

Every problem found goes into ONE StorageError naming the URI/path and the key or environment
variable to change.
"""

from __future__ import annotations

import base64
import logging
import os
import urllib.error
import urllib.request
import uuid
from pathlib import Path

from activelo_dist.config import Config
from activelo_dist.errors import StorageError
from activelo_dist.redact import redact

logger = logging.getLogger(__name__)

HTTP_TIMEOUT_S = 5.0
_MLFLOW_PROBES = ("/health", "/api/2.0/mlflow/experiments/search?max_results=1")


# ---------------------------------------------------------------------------------------------
# storage
# ---------------------------------------------------------------------------------------------
def _is_remote_uri(uri: str) -> bool:
    return "://" in uri and not uri.startswith("file://")


def _probe_local_dir(path: Path) -> str | None:
    """Create ``path`` if needed and write + remove a probe file; the failure, or None."""
    from activelo_dist.data.outputs import folder_write_error

    err = folder_write_error(path, ".preflight")
    if err is None:
        return None
    step, exc = err
    if step == "create":
        return f"cannot create folder {path} ({exc.strerror or exc})"
    return f"cannot write to {path} ({exc.strerror or exc})"


def _probe_uri(uri: str) -> str | None:
    """Write + remove a probe object under a pyarrow.fs URI (s3://, gs://, hdfs://…)."""
    from pyarrow import fs as pafs

    try:
        filesystem, base = pafs.FileSystem.from_uri(uri)
    except Exception as exc:  # ArrowInvalid (unknown scheme), OSError (credentials, region)
        return f"cannot open {uri} with pyarrow.fs ({exc})"
    probe = f"{base.rstrip('/')}/.preflight-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        filesystem.create_dir(base, recursive=True)
        with filesystem.open_output_stream(probe) as f:
            f.write(b"ok")
        filesystem.delete_file(probe)
    except Exception as exc:  # OSError from the object store (denied, no such bucket, unreachable)
        return f"cannot write to {uri} ({exc})"
    return None


def check_storage(root: str) -> str | None:
    """The problem with ``storage.root``, or None when it is writable."""
    if _is_remote_uri(root):
        why = _probe_uri(root)
    else:
        why = _probe_local_dir(Path(root.removeprefix("file://")).expanduser().resolve())
    if why:
        return f"storage.root {root!r} is not writable: {why}; set storage.root to a writable folder or s3:// URI"
    return None


# ---------------------------------------------------------------------------------------------
# MLflow
# ---------------------------------------------------------------------------------------------
def mlflow_uri_source(cfg: Config) -> str:
    """Which setting gave ``cfg.mlflow_uri()`` (the precedence of Config.mlflow_uri)."""
    if os.environ.get("ACTIVELO_MLFLOW_URI"):
        return "environment variable ACTIVELO_MLFLOW_URI"
    if cfg.storage.mlflow_uri:
        return "config key storage.mlflow_uri"
    if os.environ.get("MLFLOW_TRACKING_URI"):
        return "environment variable MLFLOW_TRACKING_URI"
    return "the default sqlite:///<storage.root>/mlflow.db"


def _auth_headers() -> dict[str, str]:
    """MLflow's own client credentials (from a Secret on a cluster), if any are set."""
    token = os.environ.get("MLFLOW_TRACKING_TOKEN")
    if token:
        return {"Authorization": f"Bearer {token}"}
    user, pw = os.environ.get("MLFLOW_TRACKING_USERNAME"), os.environ.get("MLFLOW_TRACKING_PASSWORD")
    if user and pw:
        return {"Authorization": "Basic " + base64.b64encode(f"{user}:{pw}".encode()).decode()}
    return {}


def _probe_http(uri: str, timeout_s: float) -> str | None:
    base = uri.rstrip("/")
    last = ""
    for probe in _MLFLOW_PROBES:
        req = urllib.request.Request(base + probe, headers=_auth_headers(), method="GET")
        try:
            with urllib.request.urlopen(req, timeout=timeout_s) as resp:  # noqa: S310 (http/https only)
                if 200 <= resp.status < 300:
                    return None
                last = f"GET {base + probe} answered HTTP {resp.status}"
        except urllib.error.HTTPError as exc:
            if exc.code in (401, 403):
                return (f"GET {base + probe} answered HTTP {exc.code} (credentials refused; set MLFLOW_TRACKING_TOKEN "
                        "or MLFLOW_TRACKING_USERNAME/MLFLOW_TRACKING_PASSWORD from a Secret)")
            last = f"GET {base + probe} answered HTTP {exc.code}"
            if exc.code == 404:
                continue  # no /health on this server: try the REST API
            return last
        except (urllib.error.URLError, OSError) as exc:  # refused, DNS, timeout
            reason = getattr(exc, "reason", exc)
            return f"cannot reach {base} ({reason})"
    return f"{last}: not an MLflow tracking server?"


def check_mlflow(uri: str, timeout_s: float = HTTP_TIMEOUT_S) -> str | None:
    """The problem with the MLflow tracking URI, or None when it is usable."""
    if uri.startswith(("http://", "https://")):
        return _probe_http(uri, timeout_s)
    if uri.startswith("sqlite:///"):
        db = uri[len("sqlite:///"):]
        if db in ("", ":memory:"):
            return None
        why = _probe_local_dir(Path(db).expanduser().resolve().parent)
        return f"sqlite database folder: {why}" if why else None
    if uri.startswith("file://") or "://" not in uri:
        path = uri[len("file://"):] if uri.startswith("file://") else uri
        why = _probe_local_dir(Path(path).expanduser().resolve())
        return f"MLflow file store: {why}" if why else None
    logger.info("MLflow tracking URI %s: scheme not checked by preflight", uri)
    return None


def require_mlflow(uri: str, source: str) -> str:
    """``uri`` (user info moved to MLflow's environment: ``credentials.use_uri``) if it answers
    within HTTP_TIMEOUT_S, else ONE StorageError naming it and ``source``."""
    from activelo_dist.credentials import use_uri

    uri = use_uri(uri)
    why = check_mlflow(uri)
    if why:
        raise StorageError(redact(f"MLflow tracking URI {uri!r} (from {source}) is not usable: {why}"))
    return uri


# ---------------------------------------------------------------------------------------------
# entry
# ---------------------------------------------------------------------------------------------
def preflight(cfg: Config) -> None:
    """Raise ONE StorageError listing every unusable backend; return quietly when all is well."""
    problems = []
    why = check_storage(cfg.storage.root)
    if why:
        problems.append(why)
    if cfg.tracking.enabled and _is_remote_uri(cfg.storage.root) and mlflow_uri_source(cfg).startswith("the default"):
        problems.append(
            f"storage.root {cfg.storage.root!r} is an object store, where the default sqlite MLflow database "
            "cannot live; set storage.mlflow_uri or ACTIVELO_MLFLOW_URI to an MLflow tracking server"
        )
    elif cfg.tracking.enabled and not (problems and mlflow_uri_source(cfg).startswith("the default")):
        # (a default sqlite store under an unwritable root adds nothing to the storage.root problem)
        uri = cfg.mlflow_uri()
        why = check_mlflow(uri)
        if why:
            problems.append(
                f"MLflow tracking URI {uri!r} (from {mlflow_uri_source(cfg)}) is not usable: {why}; "
                "set storage.mlflow_uri or ACTIVELO_MLFLOW_URI to a reachable tracking server "
                "(or tracking.enabled=false)"
            )
    if problems:
        raise StorageError(redact("preflight failed: " + " | ".join(problems)))
    logger.info("preflight ok: storage.root %s, MLflow %s", redact(cfg.storage.root),
                redact(cfg.mlflow_uri()) if cfg.tracking.enabled else "(tracking disabled)")
