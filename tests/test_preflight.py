"""Preflight fails at once, with one message naming the URI/path and the setting to change."""

import os
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

from activelo_dist.config import load_config
from activelo_dist.errors import StorageError
from activelo_dist.pipeline.preflight import check_mlflow, check_storage, preflight


@pytest.fixture(autouse=True)
def _no_env_uri(monkeypatch):
    for k in ("ACTIVELO_MLFLOW_URI", "MLFLOW_TRACKING_URI", "MLFLOW_TRACKING_TOKEN", "MLFLOW_TRACKING_USERNAME"):
        monkeypatch.delenv(k, raising=False)


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    return port


@pytest.fixture()
def http_server():
    """A loopback HTTP server answering the given {path: status} map (404 elsewhere)."""
    servers = []

    def start(routes: dict[str, int]) -> str:
        class H(BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802
                code = routes.get(self.path.split("?")[0], 404)
                self.send_response(code)
                self.end_headers()
                self.wfile.write(b"OK" if code == 200 else b"no")

            def log_message(self, *a):
                pass

        srv = ThreadingHTTPServer(("127.0.0.1", 0), H)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        servers.append(srv)
        return f"http://127.0.0.1:{srv.server_address[1]}"

    yield start
    for s in servers:
        s.shutdown()
        s.server_close()


def test_good_local_config_passes_and_leaves_no_probe(tmp_path):
    root = tmp_path / "runs"
    cfg = load_config(None, [f"storage.root={root}"])
    preflight(cfg)
    assert root.is_dir() and list(root.iterdir()) == []  # created, probe removed


def test_root_under_a_file_fails_even_for_root_user(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    bad = afile / "sub"
    cfg = load_config(None, [f"storage.root={bad}", f"storage.mlflow_uri=sqlite:///{tmp_path / 'ok' / 'mlflow.db'}"])
    with pytest.raises(StorageError) as ei:
        preflight(cfg)
    msg = str(ei.value)
    assert str(bad) in msg and "storage.root" in msg and "MLflow" not in msg


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_existing_but_unwritable_folder_fails():
    """/proc/self is a folder nobody (root included) can create files in: the probe write fails."""
    why = check_storage("/proc/self")
    assert why is not None and "cannot write to /proc/" in why and "storage.root" in why


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a 0o500 folder anyway")
def test_read_only_folder_fails_for_a_normal_user(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert "cannot write" in check_storage(str(ro))
    finally:
        ro.chmod(0o700)


def test_unreachable_mlflow_server_fails_fast_naming_uri_and_env(tmp_path, monkeypatch):
    uri = f"http://127.0.0.1:{_free_port()}"
    monkeypatch.setenv("ACTIVELO_MLFLOW_URI", uri)
    cfg = load_config(None, [f"storage.root={tmp_path / 'runs'}"])
    t0 = time.perf_counter()
    with pytest.raises(StorageError) as ei:
        preflight(cfg)
    assert time.perf_counter() - t0 < 10
    msg = str(ei.value)
    assert uri in msg and "ACTIVELO_MLFLOW_URI" in msg and "storage.mlflow_uri" in msg
    assert "from environment variable ACTIVELO_MLFLOW_URI" in msg


def test_both_problems_in_one_message(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    uri = f"http://127.0.0.1:{_free_port()}"
    cfg = load_config(None, [f"storage.root={afile / 'sub'}", f"storage.mlflow_uri={uri}"])
    with pytest.raises(StorageError) as ei:
        preflight(cfg)
    msg = str(ei.value)
    assert str(afile / "sub") in msg and uri in msg and "from config key storage.mlflow_uri" in msg


def test_http_server_with_health_passes(http_server, tmp_path):
    uri = http_server({"/health": 200})
    assert check_mlflow(uri) is None
    preflight(load_config(None, [f"storage.root={tmp_path}", f"storage.mlflow_uri={uri}/"]))


def test_http_server_without_health_uses_rest_api(http_server):
    assert check_mlflow(http_server({"/api/2.0/mlflow/experiments/search": 200})) is None
    why = check_mlflow(http_server({}))
    assert why is not None and "404" in why and "not an MLflow tracking server" in why
    why = check_mlflow(http_server({"/health": 401}))
    assert why is not None and "credentials" in why and "MLFLOW_TRACKING_TOKEN" in why
    why = check_mlflow(http_server({"/health": 503}))
    assert why is not None and "503" in why


def test_sqlite_and_file_uris(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert check_mlflow(f"sqlite:///{tmp_path / 'db' / 'mlflow.db'}") is None
    assert (tmp_path / "db").is_dir()
    assert "cannot create folder" in check_mlflow(f"sqlite:///{afile / 'mlflow.db'}")
    assert check_mlflow(f"file://{tmp_path / 'mlruns'}") is None
    assert "cannot create folder" in check_mlflow(f"file://{afile / 'mlruns'}")


def test_tracking_disabled_skips_mlflow(tmp_path):
    cfg = load_config(None, [f"storage.root={tmp_path}", f"storage.mlflow_uri=http://127.0.0.1:{_free_port()}",
                             "tracking.enabled=false"])
    preflight(cfg)


def test_object_store_root(tmp_path):
    """An unknown scheme fails through pyarrow.fs; an object-store root needs a tracking server."""
    why = check_storage("nosuchscheme://bucket/runs")
    assert why is not None and "pyarrow.fs" in why and "nosuchscheme://bucket/runs" in why
    cfg = load_config(None, ["storage.root=nosuchscheme://bucket/runs"])
    with pytest.raises(StorageError, match="default sqlite MLflow database"):
        preflight(cfg)


def test_default_sqlite_under_a_bad_root_is_one_problem(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(StorageError) as ei:
        preflight(load_config(None, [f"storage.root={afile / 'sub'}"]))
    msg = str(ei.value)
    assert msg.count(" | ") == 0 and "storage.root" in msg and "MLflow" not in msg
