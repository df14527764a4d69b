"""`ray start` + `ray job submit` with token auth, on loopback only (Ray 2.60).

Findings this file holds (see docs/cluster.md):
- `ray start --head` turns token auth on when a token is available (here: RAY_AUTH_TOKEN_PATH);
- the 2.60 job client sends the token only when RAY_AUTH_MODE=token is set on the client side
  (RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH / ~/.ray/auth_token alone are not enough);
- `--node-ip-address=127.0.0.1` alone is rewritten to the host's address (and GCS/raylet then
  listen on every interface); RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 keeps the node on 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.ray, pytest.mark.slow]


def _free_ports(n: int) -> list[int]:
    socks = []
    for _ in range(n):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _clean_env(home: Path) -> dict[str, str]:
    """The caller's environment minus any Ray address/auth settings, with an empty HOME."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("RAY_", "ACTIVELO_", "MLFLOW_"))}
    env["HOME"] = str(home)
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    return env


@pytest.fixture(scope="module")
def ray_head():
    """A Ray head on 127.0.0.1 with free ports and its own token; yields a dict with
    ``address`` (dashboard http URL), ``env`` (client environment that carries the token) and
    ``bare_env`` (no token). Stopped (the ``ray start --block`` process group) at the end."""
    if shutil.which("ray") is None:
        pytest.skip("the `ray` CLI is not on PATH")
    base = Path(tempfile.mkdtemp(prefix="arh", dir="/tmp"))  # short: Ray's socket paths have a length limit
    home = base / "home"
    home.mkdir()
    token_path = base / "auth_token"
    token_path.write_text(secrets.token_hex(32))
    token_path.chmod(0o600)
    gcs, dash, agent_http, agent_grpc, rt_env, metrics, client, dash_metric, as_metric = _free_ports(9)
    bare_env = _clean_env(home)
    head_env = {
        **bare_env,
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN_PATH": str(token_path),
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",  # keep the node IP 127.0.0.1 (loopback only)
        "DASHBOARD_METRIC_PORT": str(dash_metric),
        "AUTOSCALER_METRIC_PORT": str(as_metric),
    }
    cmd = [
        "ray", "start", "--head", "--block", "--node-ip-address=127.0.0.1", f"--port={gcs}",
        "--dashboard-host=127.0.0.1", f"--dashboard-port={dash}", f"--dashboard-agent-listen-port={agent_http}",
        f"--dashboard-agent-grpc-port={agent_grpc}", f"--runtime-env-agent-port={rt_env}",
        f"--metrics-export-port={metrics}", f"--ray-client-server-port={client}", "--num-cpus=2",
        "--object-store-memory=100000000", f"--temp-dir={base / 'ray'}", "--disable-usage-stats",
    ]
    log = open(base / "head.log", "w")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=head_env, cwd=base, start_new_session=True)

    def stop():
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)  # the group this fixture started; --block stops its children
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=30)
        log.close()

    address = f"http://127.0.0.1:{dash}"
    try:
        deadline = time.time() + 120
        while True:
            text = re.sub(r"\x1b\[[0-9;]*m", "", (base / "head.log").read_text())  # drop colour codes
            if "Local node IP" in text and "Local node IP: 127.0.0.1" not in text:
                raise RuntimeError(f"Ray did not keep the node on 127.0.0.1; stopped it. Log:\n{text[-2000:]}")
            try:
                urllib.request.urlopen(f"{address}/api/version", timeout=2)
            except urllib.error.HTTPError as exc:
                if exc.code == 401:  # up, and asking for the token
                    break
            except OSError:
                pass
            if proc.poll() is not None or time.time() > deadline:
                raise RuntimeError(f"ray head did not come up (rc={proc.poll()}):\n{text[-3000:]}")
            time.sleep(1)
        client_env = {**bare_env, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token_path)}
        yield {"address": address, "env": client_env, "bare_env": bare_env, "token_path": token_path, "base": base}
    finally:
        stop()
        shutil.rmtree(base, ignore_errors=True)


def _submit(ray_head, env, *entry, timeout=240):
    cmd = ["ray", "job", "submit", "--address", ray_head["address"], "--runtime-env",
           str(REPO / "deploy" / "runtime_env.yaml"), "--", *entry]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, timeout=timeout)


def test_dashboard_requires_the_token(ray_head):
    with pytest.raises(urllib.error.HTTPError) as ei:
        urllib.request.urlopen(f"{ray_head['address']}/api/jobs/", timeout=5)
    assert ei.value.code == 401
    # token present on disk but RAY_AUTH_MODE unset on the client: Ray 2.60 does not send it
    env = {**ray_head["bare_env"], "RAY_AUTH_TOKEN_PATH": str(ray_head["token_path"])}
    r = subprocess.run(["ray", "job", "list", "--address", ray_head["address"]], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode != 0 and "Authentication" in (r.stdout + r.stderr)


def test_job_client_with_token_header(ray_head):
    from ray.job_submission import JobSubmissionClient

    token = ray_head["token_path"].read_text().strip()
    client = JobSubmissionClient(ray_head["address"], headers={"Authorization": f"Bearer {token}"})
    assert isinstance(client.list_jobs(), list)


def test_submit_smoke_job_succeeds(ray_head, tmp_path):
    root = tmp_path / "runs"
    r = _submit(ray_head, ray_head["env"], "python", "jobs/smoke.py", "--config", "configs/quickstart.yaml",
                "--set", f"storage.root={root}")
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    assert "succeeded" in out
    summary = next(json.loads(line) for line in r.stdout.splitlines() if line.startswith('{"activelo_dist"'))
    assert summary["config"]["storage"]["root"] == str(root)
    # the uploaded working dir, not the checkout, provided the package (runtime_env working_dir ".")
    assert Path(summary["activelo_dist"]).parts[-2:] == ("activelo_dist", "__init__.py")
    assert not Path(summary["activelo_dist"]).is_relative_to(REPO)


def test_submitted_job_fails_cleanly_on_bad_storage(ray_head, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    r = _submit(ray_head, ray_head["env"], "python", "jobs/smoke.py", "--set", f"storage.root={afile / 'sub'}")
    out = r.stdout + r.stderr
    assert r.returncode != 0 and "preflight failed: storage.root" in out


def test_submit_active_loop_job(ray_head, tmp_path):
    """The whole active loop exactly as a user submits it; the MLflow run and artifacts it wrote."""
    root = tmp_path / "runs"
    overrides = [f"storage.root={root}", "data.synth_preset=tiny", "itss.u=2", "ais.h=1", "ais.n_augmentations=3",
                 "strategy.names=[activelo]", "strategy.rounds=1", "strategy.epochs_init=1",
                 "strategy.epochs_round=1", "preprocessing.n_points=256", "tracking.experiment=submitted"]
    sets = [a for o in overrides for a in ("--set", o)]
    r = _submit(ray_head, ray_head["env"], "python", "jobs/active_loop.py", "--config", "configs/quickstart.yaml",
                *sets, timeout=900)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert "succeeded" in out
    state = json.loads((root / "runs" / "submitted" / "activelo-s0" / "state.json").read_text())
    assert state["finished"] and len(state["selected"]) == 3
    from mlflow.tracking import MlflowClient

    client = MlflowClient(f"sqlite:///{root}/mlflow.db")
    exp = client.get_experiment_by_name("submitted")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`activelo.kind` = 'loop'")
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    assert "avg/rpe_t" in runs[0].data.metrics
    arts = {a.path for a in client.list_artifacts(runs[0].info.run_id)}
    assert {"round00", "round01", "final", "config.yaml"} <= arts
    final = {a.path for a in client.list_artifacts(runs[0].info.run_id, "final/model")}
    assert "final/model/model.pt" in final


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-v"]))
