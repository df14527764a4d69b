"""Nothing lost, nothing leaked: ground truth never overwritten, no secret on disk, one writer per
storage root, authenticated MLflow, and one line for every failure.

Real parts: files on disk, the `activelo` CLI in a subprocess, a local HTTP server on 127.0.0.1
that checks the Authorization header, real YAML files.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from activelo_dist.errors import ConfigError, DataError, StorageError
from tests.helpers import copy_pool, one_error_line

REPO = Path(__file__).resolve().parents[1]


def cli(*args, env=None, timeout=300, cwd=None, input=None):
    e = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "ACTIVELO_MLFLOW"))}
    e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "activelo_dist", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=e, cwd=cwd, input=input)



def tree_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------------------------------------
# inputs are never outputs
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("command", [["baseline", "--method", "icp-po2po"],
                                     ["evaluate", "--checkpoint", "CKPT"]])
def test_poses_out_into_the_dataset_is_refused_and_ground_truth_kept(tiny_pool, tmp_path, command):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    before = tree_bytes(tmp_path / "pool" / "poses")
    command = [str(REPO / "models" / "synthetic-benchmark.pt") if a == "CKPT" else a for a in command]
    for target in (tmp_path / "pool" / "poses", tmp_path / "pool" / "sequences" / "x"):
        r = cli(*command, "--catalog", cat, "--poses-out", target, "--out", tmp_path / "r.json", "--force",
                "--set", f"storage.root={tmp_path / 'root'}")
        msg = one_error_line(r)
        assert "dataset root" in msg and str(tmp_path / "pool") in msg, msg
    assert tree_bytes(tmp_path / "pool" / "poses") == before


def test_itss_out_onto_a_ground_truth_file_is_refused_even_with_force(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    gt = sorted((tmp_path / "pool" / "poses").glob("*.txt"))[0]
    before = gt.read_bytes()
    msg = one_error_line(cli("itss", "--catalog", cat, "--u", "1", "--out", gt, "--force",
                             "--set", f"storage.root={tmp_path / 'root'}"))
    assert "dataset root" in msg and "--force does not override" in msg
    assert gt.read_bytes() == before


def test_poses_out_that_is_a_file_fails_before_any_work(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    t0 = time.perf_counter()
    msg = one_error_line(cli("baseline", "--method", "icp-po2po", "--catalog", cat, "--poses-out", f,
                             "--out", tmp_path / "r.json", "--set", f"storage.root={tmp_path / 'root'}"))
    assert "--poses-out" in msg and "not a folder" in msg
    assert f.read_text() == "mine" and not (tmp_path / "r.json").exists()
    assert time.perf_counter() - t0 < 60


def test_temporary_files_never_follow_a_planted_symlink(tmp_path):
    from activelo_dist.data.kitti import write_poses_file
    from activelo_dist.data.outputs import atomic_write_text

    victim = tmp_path / "elsewhere.txt"
    victim.write_text("precious\n")
    out = tmp_path / "out"
    out.mkdir()
    for name in ("04.txt", "a.json"):  # the old fixed names were <name>.tmp and .<name>.tmp
        (out / f"{name}.tmp").symlink_to(victim)
        (out / f".{name}.tmp").symlink_to(victim)
    write_poses_file(out / "04.txt", np.tile(np.eye(4), (3, 1, 1)))
    atomic_write_text(out / "a.json", "{}")
    assert victim.read_text() == "precious\n"
    assert len((out / "04.txt").read_text().splitlines()) == 3 and (out / "a.json").read_text() == "{}"
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp") and not p.is_symlink()]  # none left behind


def test_commands_writing_into_a_folder_keep_the_users_files(tmp_path):
    # data synth: a folder holding the user's catalog and poses
    pool = tmp_path / "mine"
    (pool / "poses").mkdir(parents=True)
    (pool / "poses" / "00.txt").write_text("user's poses\n")
    (pool / "catalog.parquet").write_bytes(b"user's catalog")
    msg = one_error_line(cli("data", "synth", "--preset", "tiny", "--out", pool, "--no-ray"))
    assert "--force" in msg and "did not write" in msg
    assert (pool / "poses" / "00.txt").read_text() == "user's poses\n"
    assert (pool / "catalog.parquet").read_bytes() == b"user's catalog"
    # compare: a folder holding the user's table.md / table.json (fails on them before reading MLflow)
    cmp_dir = tmp_path / "cmp"
    cmp_dir.mkdir()
    (cmp_dir / "table.md").write_text("my table")
    (cmp_dir / "table.json").write_text('{"mine": 1}')
    msg = one_error_line(cli("compare", "--experiment", "x", "--out", cmp_dir,
                             "--set", f"storage.root={tmp_path / 'root'}"))
    assert "table" in msg and "--force" in msg
    assert (cmp_dir / "table.md").read_text() == "my table"
    # data preview: a folder of the user's files
    prev = tmp_path / "prev"
    prev.mkdir()
    (prev / "holiday.png").write_bytes(b"png")
    msg = one_error_line(cli("data", "preview", str(tmp_path), "--sequence", "00", "--out", prev))
    assert "holiday.png" in msg and "--force" in msg


def test_claim_folder_lets_the_same_command_write_again(tmp_path):
    from activelo_dist.data.outputs import claim_folder

    d = tmp_path / "d"
    claim_folder(d, "activelo data preview")
    (d / "a.png").write_bytes(b"x")
    claim_folder(d, "activelo data preview")  # its own files: no --force needed
    with pytest.raises(StorageError, match="did not write"):
        claim_folder(d, "activelo compare", files=["a.png"])
    claim_folder(d, "activelo compare", files=["a.png"], force=True)


def test_names_that_become_folders_are_checked_like_sequence_ids(tmp_path):
    from activelo_dist.config import load_config

    for bad in ("../../x", "a/b", "..", ""):
        with pytest.raises(ConfigError, match="tracking.experiment"):
            load_config(None, [f"tracking.experiment={bad}"])
    assert load_config(None, ["tracking.experiment=bench_2.v1"]).tracking.experiment == "bench_2.v1"
    msg = one_error_line(cli("train", "--epochs", "1", "--name", "../../x", "--set", f"storage.root={tmp_path / 'r'}"))
    assert "--name" in msg and "'../../x'" in msg
    assert not (tmp_path / "x").exists() and not (tmp_path.parent / "x").exists()


# ---------------------------------------------------------------------------------------------
# config files and values
# ---------------------------------------------------------------------------------------------
def test_nested_aliases_are_refused_at_once(tmp_path):
    lines = ['a0: &a0 ["x", "x", "x", "x", "x", "x", "x", "x", "x", "x"]']
    for i in range(1, 8):  # 8 levels (10^8 strings): before the fix ~300 MB and seconds; 9 levels took >8 GB
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\ntrain:\n  lr: *a9\n")
    t0 = time.perf_counter()
    msg = one_error_line(cli("train", "--epochs", "1", "--config", bomb))
    assert time.perf_counter() - t0 < 30
    assert str(bomb) in msg and "alias" in msg and "line 2" in msg


def test_duplicate_keys_are_refused_and_an_empty_file_warns(tmp_path, caplog):
    from activelo_dist.config import load_config

    dup = tmp_path / "dup.yaml"
    dup.write_text("train:\n  lr: 0.1\n  epochs_x: 1\ntrain:\n  lr: 0.2\n")
    with pytest.raises(ConfigError, match=r"dup.yaml: line 4 key 'train' given twice \(first on line 1\)"):
        load_config(dup)
    inner = tmp_path / "inner.yaml"
    inner.write_text("train:\n  lr: 0.1\n  lr: 0.2\n")
    with pytest.raises(ConfigError, match="key 'lr' given twice"):
        load_config(inner)
    empty = tmp_path / "empty.yaml"
    empty.write_text("# nothing here\n")
    with caplog.at_level("WARNING"):
        load_config(empty)
    assert any("empty.yaml" in r.getMessage() and "sets nothing" in r.getMessage() for r in caplog.records)


def test_out_of_range_numbers_fail_with_one_line(tmp_path):
    from activelo_dist.config import load_config

    for item, key in [("train.lr=.inf", "train.lr"), ("train.lr=.nan", "train.lr"), ("ais.srl_weight=-.inf", "ais"),
                      ("itss.lambdas=[1, 1, 1, 1, .inf]", "itss.lambdas"), ("train.seed=" + "9" * 20, "train.seed")]:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_config(None, [item])
    big = "9" * 5000
    msg = one_error_line(cli("itss", "--out", tmp_path / "s.json", "--set", f"itss.u={big}"))
    assert "itss.u" in msg and len(msg) < 300
    y = tmp_path / "big.yaml"
    y.write_text(f"itss:\n  u: {big}\n")
    msg = one_error_line(cli("itss", "--out", tmp_path / "s.json", "--config", y))
    assert "big.yaml" in msg and "line 2" in msg and len(msg) < 300


# ---------------------------------------------------------------------------------------------
# one writer per storage root
# ---------------------------------------------------------------------------------------------
_HOLDER = """
import sys, time
from activelo_dist.pipeline.lock import hold_root
hold_root(sys.argv[1], "activelo run")
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


def _holder(root: Path, seconds: float):
    e = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, str(root), str(seconds)], stdout=subprocess.PIPE, text=True,
                         env=e)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def test_a_second_run_on_the_same_storage_root_is_refused_naming_the_holder(tmp_path):
    root = tmp_path / "root"
    p = _holder(root, 120)
    try:
        t0 = time.perf_counter()
        msg = one_error_line(cli("run", "--set", f"storage.root={root}", "--set", "tracking.enabled=false"))
        assert f"pid {p.pid}" in msg and "in use by another activelo process" in msg and "activelo run" in msg
        assert time.perf_counter() - t0 < 60
        msg = one_error_line(cli("train", "--epochs", "1", "--set", f"storage.root={root}",
                                 "--set", "tracking.enabled=false"))
        assert f"pid {p.pid}" in msg
    finally:
        p.kill()
        p.wait()
    assert not (root / "pool").exists()  # the refused run did no work


def test_a_lock_left_by_a_dead_process_is_taken_over_with_a_line(tmp_path, caplog):
    from activelo_dist.pipeline.lock import hold_root, release_root

    root = tmp_path / "root"
    p = _holder(root, 120)
    p.kill()  # SIGKILL: no clean-up ran, its record stays in the lock file
    p.wait()
    assert json.loads((root / ".activelo.lock").read_text())["pid"] == p.pid
    with caplog.at_level("WARNING"):
        hold_root(root, "activelo run")
    try:
        assert any(f"took over the lock left by pid {p.pid}" in r.getMessage() and "no longer running" in r.getMessage()
                   for r in caplog.records)
        assert json.loads((root / ".activelo.lock").read_text())["pid"] == os.getpid()
    finally:
        release_root(root)
    # a holder that ends normally leaves no record: the next one takes the lock silently
    p = _holder(root, 0)
    p.wait()
    assert (root / ".activelo.lock").read_text() == ""


# ---------------------------------------------------------------------------------------------
# credentials and tracking servers
# ---------------------------------------------------------------------------------------------
SECRET_USER, SECRET_PW = "alice", "s/e@c:r%t"  # every character the issue names


class _AuthServer:
    """An MLflow-like /health endpoint on 127.0.0.1 that answers 200 only with the right Basic header."""

    def __init__(self, user: str, pw: str):
        import base64
        import http.server
        import threading

        want = "Basic " + base64.b64encode(f"{user}:{pw}".encode()).decode()
        seen = self.seen = []

        class H(http.server.BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802
                seen.append(self.headers.get("Authorization"))
                ok = self.headers.get("Authorization") == want
                self.send_response(200 if ok else 401)
                self.end_headers()
                self.wfile.write(b"OK" if ok else b"denied")

            def log_message(self, *a):
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), H)
        self.port = self.httpd.server_address[1]
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()


@pytest.fixture
def auth_server():
    s = _AuthServer(SECRET_USER, SECRET_PW)
    yield s
    s.close()


@pytest.fixture
def clean_mlflow_env(monkeypatch):
    for k in list(os.environ):
        if k.startswith("MLFLOW_") or k == "ACTIVELO_MLFLOW_URI":
            monkeypatch.delenv(k)
    yield monkeypatch
    for k in list(os.environ):
        if k.startswith("MLFLOW_"):
            os.environ.pop(k)


def test_preflight_accepts_an_authenticated_server_with_userinfo_or_mlflow_variables(auth_server, clean_mlflow_env,
                                                                                    tmp_path):
    from urllib.parse import quote

    from activelo_dist.config import load_config
    from activelo_dist.pipeline.preflight import preflight

    raw = f"http://{SECRET_USER}:{SECRET_PW}@127.0.0.1:{auth_server.port}/"
    enc = f"http://{SECRET_USER}:{quote(SECRET_PW, safe='')}@127.0.0.1:{auth_server.port}/"
    for uri in (raw, enc):
        for k in ("MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD"):
            os.environ.pop(k, None)
        clean_mlflow_env.setenv("ACTIVELO_MLFLOW_URI", uri)
        cfg = load_config(None, [f"storage.root={tmp_path}"])
        preflight(cfg)  # no error: the server saw the right header
        assert cfg.mlflow_uri() == f"http://127.0.0.1:{auth_server.port}/"
    # MLflow's own variables
    clean_mlflow_env.setenv("ACTIVELO_MLFLOW_URI", f"http://127.0.0.1:{auth_server.port}/")
    clean_mlflow_env.setenv("MLFLOW_TRACKING_USERNAME", SECRET_USER)
    clean_mlflow_env.setenv("MLFLOW_TRACKING_PASSWORD", SECRET_PW)
    preflight(load_config(None, [f"storage.root={tmp_path}"]))
    clean_mlflow_env.setenv("MLFLOW_TRACKING_PASSWORD", "wrong")
    with pytest.raises(StorageError, match="HTTP 401"):
        preflight(load_config(None, [f"storage.root={tmp_path}"]))


def test_secrets_with_special_characters_are_masked_and_never_written(auth_server, clean_mlflow_env, tmp_path):
    from activelo_dist.config import flat_params, load_config, write_config
    from activelo_dist.redact import redact

    for pw in (SECRET_PW, "p@ss", "a/b", "x:y", "100%", "@/:%"):
        uri = f"https://{SECRET_USER}:{pw}@mlflow.example.org:5000/path"
        out = redact(f"error: cannot reach {uri} (timeout); also '{uri}'")
        assert pw not in out.replace(SECRET_USER, "") and "mlflow.example.org:5000/path" in out, out
    uri = f"http://{SECRET_USER}:{SECRET_PW}@127.0.0.1:{auth_server.port}/"
    cfg = load_config(None, [f"storage.root={tmp_path}", f"storage.mlflow_uri={uri}"])
    write_config(cfg, tmp_path / "config.yaml")
    assert SECRET_PW not in (tmp_path / "config.yaml").read_text()
    assert not [v for v in flat_params(cfg).values() if SECRET_PW in str(v)]
    # the CLI: a refused password is named by its URI with the secret masked, on one line, and not in any log
    bad = f"http://{SECRET_USER}:{SECRET_PW}x@127.0.0.1:{auth_server.port}/"
    r = cli("itss", "--out", tmp_path / "s.json", "--set", f"storage.root={tmp_path / 'r'}",
            env={"ACTIVELO_MLFLOW_URI": bad})
    msg = one_error_line(r)
    assert "HTTP 401" in msg and SECRET_PW not in r.stderr + r.stdout
    for f in (tmp_path / "r").rglob("*"):
        if f.is_file():
            assert SECRET_PW.encode() not in f.read_bytes(), f


def _black_hole():
    """A listening socket on 127.0.0.1 that accepts and never answers (a hung server)."""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(16)
    return s


@pytest.mark.parametrize("command", [["compare", "--experiment", "x", "--out", "OUT", "--tracking-uri", "URI"],
                                     ["train", "--epochs", "1"], ["itss", "--out", "OUT/s.json"]])
def test_an_unreachable_tracking_server_fails_fast_with_one_line(tmp_path, command):
    import socket

    hole = _black_hole()
    closed = socket.socket()
    closed.bind(("127.0.0.1", 0))
    closed_port = closed.getsockname()[1]
    closed.close()  # nothing listens there: connection refused
    try:
        for uri in (f"http://127.0.0.1:{hole.getsockname()[1]}/", f"http://u:pw@127.0.0.1:{closed_port}/"):
            args = [str(tmp_path / "out") if a == "OUT" else uri if a == "URI" else a.replace("OUT", str(tmp_path))
                    for a in command]
            t0 = time.perf_counter()
            r = cli(*args, "--set", f"storage.root={tmp_path / 'r'}", env={"ACTIVELO_MLFLOW_URI": uri})
            took = time.perf_counter() - t0
            msg = one_error_line(r)
            assert "MLflow tracking URI" in msg and "pw" not in msg.replace("pw@", "") and took < 20, (took, msg)
    finally:
        hole.close()


# ---------------------------------------------------------------------------------------------
# files read as scans
# ---------------------------------------------------------------------------------------------
def test_unrecognised_files_in_a_velodyne_folder_are_listed_and_fail_strict(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    velo = sorted((tmp_path / "pool" / "sequences").iterdir())[0] / "velodyne"
    (velo / "abc.bin").write_bytes(b"\0" * 16)
    (velo / "000004.BIN").write_bytes(b"\0" * 16)
    r = cli("data", "validate", cat)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "abc.bin" in r.stdout and "000004.BIN" in r.stdout and "unrecognised" in r.stdout
    r = cli("data", "validate", cat, "--strict")
    assert r.returncode == 1 and "abc.bin" in r.stdout, (r.stdout, r.stderr[-2000:])


def test_a_fifo_or_an_outside_symlink_is_not_read_as_a_scan(tiny_pool, tmp_path, monkeypatch):
    from activelo_dist.data.kitti import KittiSequence, read_scan

    cat = copy_pool(tiny_pool, tmp_path / "pool")
    seq_dir = sorted((tmp_path / "pool" / "sequences").iterdir())[0]
    scan = seq_dir / "velodyne" / "000001.bin"
    outside = tmp_path / "outside.bin"
    outside.write_bytes(scan.read_bytes())
    scan.unlink()
    os.mkfifo(scan)
    with pytest.raises(DataError, match="not a regular file .a FIFO."):
        read_scan(scan)
    r = cli("data", "validate", cat, timeout=60)
    assert r.returncode == 1 and "a FIFO" in r.stdout, r.stdout
    # a symlink leaving the root: refused unless ACTIVELO_ALLOW_SYMLINKS=1
    scan.unlink()
    scan.symlink_to(outside)
    seq = KittiSequence(tmp_path / "pool", seq_dir.name)
    with pytest.raises(DataError, match="outside the dataset root"):
        seq.load_scan(1)
    monkeypatch.setenv("ACTIVELO_ALLOW_SYMLINKS", "1")
    assert len(seq.load_scan(1)) > 0
    monkeypatch.delenv("ACTIVELO_ALLOW_SYMLINKS")
    scan.unlink()
    (seq_dir / "velodyne" / "inside.dat").write_bytes(outside.read_bytes())
    scan.symlink_to(seq_dir / "velodyne" / "inside.dat")  # a link within the root is fine
    assert len(seq.load_scan(1)) > 0


def test_baseline_on_a_catalog_with_a_fifo_scan_does_not_hang(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    scan = sorted((tmp_path / "pool" / "sequences").iterdir())[0] / "velodyne" / "000001.bin"
    scan.unlink()
    os.mkfifo(scan)
    t0 = time.perf_counter()
    r = cli("baseline", "--method", "icp-po2po", "--catalog", cat, "--out", tmp_path / "b.json",
            "--set", f"storage.root={tmp_path / 'root'}", "--set", "evaluation.parallel=local",
            "--set", "evaluation.plots=false", timeout=120)
    assert time.perf_counter() - t0 < 120 and "a FIFO" in r.stderr + r.stdout, r.stderr[-2000:]


# ---------------------------------------------------------------------------------------------
# a bad checkpoint fails before any work
# ---------------------------------------------------------------------------------------------
def test_a_malformed_checkpoint_fails_up_front_with_one_line(tmp_path):
    import torch

    good = torch.load(REPO / "models" / "synthetic-benchmark.pt", weights_only=True)
    k0 = next(iter(good["model_state"]))
    broken = {
        "shape": {**good, "model_state": {**good["model_state"], k0: torch.zeros(3, 3)}},
        "config": {**good, "model_config": {**good["model_config"], "feature_dim": 32}},
        "nan": {**good, "model_state": {**good["model_state"], k0: torch.full_like(good["model_state"][k0], float("nan"))}},
        "junk": {**good, "model_config": {**good["model_config"], "levels": "two"}},
    }
    from activelo_dist.model.infer import verify_checkpoint

    for name, ckpt in broken.items():
        path = tmp_path / f"{name}.pt"
        torch.save(ckpt, path)
        with pytest.raises(StorageError, match=str(path)):
            verify_checkpoint(path)


def test_evaluate_with_a_malformed_checkpoint_fails_before_any_work(tiny_pool, tmp_path):
    import torch

    good = torch.load(REPO / "models" / "synthetic-benchmark.pt", weights_only=True)
    k0 = next(iter(good["model_state"]))
    broken = {"shape": {**good, "model_state": {**good["model_state"], k0: torch.zeros(3, 3)}}}
    for name, ckpt in broken.items():  # the command: one line, before any work
        path = tmp_path / f"{name}.pt"
        torch.save(ckpt, path)
        r = cli("evaluate", "--checkpoint", path, "--catalog", tiny_pool, "--out", tmp_path / f"{name}.json",
                "--set", f"storage.root={tmp_path / 'root'}")
        msg = one_error_line(r)
        assert str(path) in msg and "failed:" not in r.stderr, (name, r.stderr[-1500:])
        assert not (tmp_path / f"{name}.json").exists() and not (tmp_path / f"{name}_poses").exists()


@pytest.mark.slow
def test_a_diverging_training_stops_with_one_line_naming_the_epoch_and_the_setting(tiny_pool, tmp_path):
    t0 = time.perf_counter()
    r = cli("train", "--catalog", tiny_pool, "--epochs", "2", "--set", "train.lr=1.0e+30",
            "--set", f"storage.root={tmp_path / 'r'}", "--set", "tracking.enabled=false",
            "--set", "preprocessing.n_points=128", "--set", "model.min_level_points=16", timeout=600)
    msg = one_error_line(r)
    assert "training diverged in global epoch 1" in msg and "train.lr" in msg, msg
    assert time.perf_counter() - t0 < 400  # no retries of a run that cannot succeed


# ---------------------------------------------------------------------------------------------
# say what happened
# ---------------------------------------------------------------------------------------------
def _fake_state(run_dir: Path, steps: list[str], finished: bool = False) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "state.json").write_text(json.dumps({"steps_done": steps, "finished": finished}))


def _while_held(root: Path, *args):
    """``activelo <args>`` while another process holds ``root``'s lock: a run stops there, right
    after saying what it resumes."""
    p = _holder(root, 120)
    try:
        return cli(*args)
    finally:
        p.kill()
        p.wait()


def test_a_rerun_says_what_it_resumes_or_reuses(tmp_path):
    root = tmp_path / "quick"  # named after the experiment: run folders sit in the root
    _fake_state(root / "activelo-s0", ["init", "train:0", "eval:0", "score:0", "select:0", "train:1", "eval:1",
                                       "score:1", "select:1", "train:2"])
    _fake_state(root / "random-s0", ["init", "train:0"])
    args = ["--set", f"storage.root={root}", "--set", "tracking.experiment=quick", "--set", "tracking.enabled=false",
            "--set", "strategy.names=[activelo,random,srl]", "--set", "strategy.rounds=3"]
    r = _while_held(root, "run", *args)
    assert "activelo-s0: rounds 0-1 done, resuming at round 2" in r.stdout, r.stdout
    assert "random-s0: init, train:0 done, resuming in round 0" in r.stdout and "srl-s0" not in r.stdout
    for name in ("activelo-s0", "random-s0", "srl-s0"):
        _fake_state(root / name, ["init"], finished=True)
    r = _while_held(root, "run", *args)
    assert "all runs finished; printing the table" in r.stdout, r.stdout


def test_ctrl_c_line_names_what_is_saved_and_the_command_that_resumes(tmp_path):
    from activelo_dist.config import load_config
    from activelo_dist.pipeline.resume_info import interrupted_line

    cfg = load_config(None, [f"storage.root={tmp_path / 'quick'}", "tracking.experiment=quick"])
    _fake_state(tmp_path / "quick" / "activelo-s0", ["init", "train:0", "eval:0", "score:0", "select:0"])
    line = interrupted_line(cfg, ["run", "--config", "configs/quick start.yaml"])
    assert line.startswith("interrupted: activelo-s0: round 0 done, resuming at round 1")
    assert f"saved in {tmp_path / 'quick'}" in line
    assert line.endswith("resume with: activelo run --config 'configs/quick start.yaml'")


def test_the_procedural_drives_fallback_is_said_in_the_cli_process(tmp_path, monkeypatch, caplog):
    import activelo_dist.data.synth.presets as presets
    from activelo_dist.cli.loop import _say_pool_source
    from activelo_dist.config import load_config

    monkeypatch.setattr(presets, "default_kitti_poses", lambda: None)  # a clone not beside ../shared
    cfg = load_config(None, [f"storage.root={tmp_path}", "data.synth_preset=quickstart"])
    with caplog.at_level("WARNING"):
        _say_pool_source(cfg)
    assert any("procedural drives" in r.getMessage() for r in caplog.records)


@pytest.mark.slow
def test_ctrl_c_during_run_prints_the_resume_line_and_the_rerun_says_it_resumed(tiny_pool, tmp_path):
    import signal

    from tests.helpers import TINY_LOOP_CONFIG

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(TINY_LOOP_CONFIG.replace("{experiment}", "cc").format(root=tmp_path / "cc", catalog=tiny_pool))
    e = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "ACTIVELO_MLFLOW"))}
    e["PYTHONPATH"] = str(REPO)
    # A user's Ctrl-C reaches a foreground process whose SIGINT is the default. A suite started in the
    # background by a non-interactive shell (`bash .ci/run &`) hands its children SIGINT ignored, and
    # Python keeps an inherited SIG_IGN: the run would never see the interrupt. So the child starts
    # with the default disposition, as at a terminal.
    p = subprocess.Popen([sys.executable, "-m", "activelo_dist", "run", "--config", str(cfg)], env=e,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    state = tmp_path / "cc" / "activelo-s0" / "state.json"
    t0 = time.time()
    while time.time() - t0 < 600 and not (state.is_file() and "train:0" in state.read_text()):
        time.sleep(1)
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=300)
    assert p.returncode == 130, (out[-1500:], err[-1500:])
    line = [ln for ln in err.splitlines() if ln.startswith("interrupted:")]
    assert line and "activelo-s0" in line[0] and f"resume with: activelo run --config {cfg}" in line[0], err[-2000:]
    assert "interrupted:" in (tmp_path / "cc" / "run.log").read_text()
    r = cli("run", "--config", cfg, timeout=900)
    assert r.returncode == 0 and "activelo-s0: " in r.stdout.splitlines()[0], r.stdout[:1000]


def test_data_synth_reruns_into_its_own_pool_without_force(tiny_pool, tmp_path):
    import shutil

    pool = tmp_path / "pool"
    shutil.copytree(tiny_pool.parent, pool)  # generated in process: no folder stamp, the catalog's own stamp
    (pool / ".activelo-written-by.json").unlink(missing_ok=True)
    r = cli("data", "synth", "--preset", "tiny", "--out", pool, "--no-ray")
    assert r.returncode == 0, r.stderr[-2000:]
    r = cli("data", "synth", "--preset", "tiny", "--out", pool, "--no-ray")  # now stamped: again without --force
    assert r.returncode == 0, r.stderr[-2000:]
