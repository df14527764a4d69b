"""Hardening: a user's mistake or an attacker's file, and what must happen (one section per concern).

Real parts: files on disk, the `activelo` CLI in a subprocess, a local Ray cluster for the
listener checks, MLflow in SQLite.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from activelo_dist.data.kitti import load_poses_file, read_scan, write_poses_file, write_scan
from activelo_dist.errors import ConfigError, DataError, StorageError
from activelo_dist.pipeline.itss import ItssResult
from tests.helpers import TINY_LOOP_CONFIG, copy_pool, one_error_line

REPO = Path(__file__).resolve().parents[1]


def cli(*args, env=None, timeout=300, cwd=None):
    e = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "ACTIVELO_MLFLOW_URI")}
    e["PYTHONPATH"] = str(REPO) + os.pathsep + e.get("PYTHONPATH", "")
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "activelo_dist", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=e, cwd=cwd)



# ---------------------------------------------------------------------------------------------
# a crafted model.pt must not run code
# ---------------------------------------------------------------------------------------------
class _Evil:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil_checkpoint(tmp_path: Path) -> tuple[Path, Path]:
    import torch

    marker = tmp_path / "PWNED"
    ck = tmp_path / "evil"
    ck.mkdir()
    torch.save({"model_state": {}, "model_config": {}, "payload": _Evil(marker)}, ck / "model.pt")
    return ck, marker


def test_crafted_checkpoint_is_refused_and_runs_nothing(tmp_path):
    from activelo_dist.model.infer import load_checkpoint

    ck, marker = _evil_checkpoint(tmp_path)
    with pytest.raises(StorageError) as ei:
        load_checkpoint(ck)
    msg = str(ei.value)
    assert "\n" not in msg and "model.pt" in msg and "refused" in msg and "system" in msg
    assert not marker.exists()
    r = cli("evaluate", "--checkpoint", ck, "--catalog", tmp_path / "none.parquet",
            "--set", f"storage.root={tmp_path / 'root'}")
    assert "refused" in one_error_line(r)
    r = cli("train", "--init", ck, "--catalog", tmp_path / "none.parquet", "--sequences", "a", "--epochs", "1",
            "--set", f"storage.root={tmp_path / 'root'}")
    assert "refused" in one_error_line(r)
    assert not marker.exists()


def test_our_checkpoints_with_numpy_history_still_load(tmp_path):
    import torch

    from activelo_dist.model.infer import read_checkpoint
    from activelo_dist.model.net import NetParams
    from activelo_dist.pipeline.train import save_checkpoint

    model = torch.nn.Linear(3, 3)
    opt = torch.optim.Adam(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    opt.step()
    save_checkpoint(tmp_path, model, opt, NetParams(), {"n_points": 64}, 2,
                    [{"loss": np.float64(0.5), "global_epoch": np.int64(2)}])
    ck = read_checkpoint(tmp_path)
    assert ck["history"] == [{"loss": 0.5, "global_epoch": 2}] and type(ck["history"][0]["loss"]) is float
    assert ck["global_epoch"] == 2 and "state" in ck["optimizer_state"]


# ---------------------------------------------------------------------------------------------
# caches see file content
# ---------------------------------------------------------------------------------------------
def _itss(cfg_root: Path, catalog: Path, out: Path) -> ItssResult:
    from activelo_dist.config import load_config
    from activelo_dist.pipeline.itss import run_itss

    cfg = load_config([], [f"storage.root={cfg_root}", "tracking.enabled=false", "itss.n_intervals=1"])
    return run_itss(cfg, catalog, 1, out, use_ray=False)


def _feature(res: ItssResult, sid: str, col: str) -> float:
    t = pq.read_table(res.features_path).to_pydict()
    return t[col][t["sequence_id"].index(sid)]


def test_edited_pose_file_and_fixed_scan_are_recomputed(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    root = cat.parent
    out = tmp_path / "sel" / "selection.json"
    scan = root / "sequences" / "clear001" / "velodyne" / "000003.bin"
    good = scan.read_bytes()
    scan.write_bytes(good[:-6])  # truncated
    r1 = _itss(tmp_path / "r", cat, out)
    assert "clear001" in [e["sequence_id"] for e in r1.excluded]
    scan.write_bytes(good)  # fixed: same name, new content
    r2 = _itss(tmp_path / "r", cat, out)
    assert not r2.features_reused and r2.excluded == []
    v_old = _feature(r2, "clear000", "v_mean")
    # tripled translations in a pose file: a new v_mean, not the cached one
    pose_file = root / "poses" / "clear000.txt"
    T = load_poses_file(pose_file)
    T[:, :3, 3] *= 3.0
    write_poses_file(pose_file, T)
    r3 = _itss(tmp_path / "r", cat, out)
    assert not r3.features_reused
    assert _feature(r3, "clear000", "v_mean") > 2.0 * v_old  # speeds scale with the translations
    # unchanged files: the cache is reused
    assert _itss(tmp_path / "r", cat, out).features_reused


# ---------------------------------------------------------------------------------------------
# outputs: not an input, no silent overwrite of a foreign file, atomic
# ---------------------------------------------------------------------------------------------
def test_out_that_is_an_input_or_a_foreign_file_is_refused(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    before = cat.read_bytes()
    root = f"storage.root={tmp_path / 'r'}"
    msg = one_error_line(cli("itss", "--catalog", cat, "--out", cat, "--local", "--u", 1, "--set", root,
                             "--set", "tracking.enabled=false", "--set", "itss.n_intervals=1"))
    assert "also an input" in msg and cat.read_bytes() == before
    msg = one_error_line(cli("baseline", "--method", "icp-po2po", "--catalog", cat, "--out", cat, "--set", root))
    assert "also an input" in msg and cat.read_bytes() == before
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    msg = one_error_line(cli("data", "catalog", cat.parent, "--out", notes))
    assert "--force" in msg and notes.read_text() == "my notes\n"
    # a catalog this command wrote is replaced; a foreign file only with --force
    mine = tmp_path / "mine.parquet"
    assert cli("data", "catalog", cat.parent, "--out", mine).returncode == 0
    assert cli("data", "catalog", cat.parent, "--out", mine).returncode == 0
    assert cli("data", "catalog", cat.parent, "--out", notes, "--force").returncode == 0
    assert pq.read_table(notes).num_rows == 8
    assert not list(tmp_path.glob(".*.tmp")) and not list(tmp_path.glob("*.tmp"))  # atomic: no leftovers


def test_output_location_checked_before_any_work(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    t0 = time.perf_counter()
    msg = one_error_line(cli("itss", "--catalog", cat, "--out", blocker / "sel.json", "--local", "--u", 1,
                             "--set", f"storage.root={tmp_path / 'r'}", "--set", "tracking.enabled=false",
                             "--set", "itss.n_intervals=1"))
    assert str(blocker) in msg and "cannot create" in msg
    assert not (tmp_path / "r" / "features").exists()
    assert time.perf_counter() - t0 < 30
    folder = tmp_path / "outdir"
    folder.mkdir()
    assert "is a directory" in one_error_line(cli("baseline", "--method", "icp-po2po", "--catalog", cat,
                                                  "--out", folder, "--set", f"storage.root={tmp_path / 'r'}"))


# ---------------------------------------------------------------------------------------------
# every listener of a local run on the loopback (Ray Train with 1 and 2 workers)
# ---------------------------------------------------------------------------------------------
def listeners_during(args: list, timeout: float = 300, output: Path | None = None) -> tuple[int, dict]:
    """Run the CLI; poll the LISTEN sockets of its process tree (psutil) until it exits.
    stdout and stderr together go to ``output`` when given."""
    import psutil

    env = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "ACTIVELO_MLFLOW_URI")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    sink = open(output, "w") if output is not None else subprocess.DEVNULL  # noqa: SIM115
    p = subprocess.Popen([sys.executable, "-m", "activelo_dist", *map(str, args)], env=env,
                         stdout=sink, stderr=subprocess.STDOUT)
    seen: dict = {}
    t0 = time.time()
    while p.poll() is None and time.time() - t0 < timeout:
        try:
            procs = [psutil.Process(p.pid), *psutil.Process(p.pid).children(recursive=True)]
        except psutil.Error:
            break
        for pr in procs:
            try:
                for c in pr.net_connections(kind="inet"):
                    if c.status == psutil.CONN_LISTEN:
                        seen.setdefault((c.laddr.ip, c.laddr.port), " ".join(pr.cmdline()[:2])[:80])
            except psutil.Error:
                pass
        time.sleep(0.1)
    if p.poll() is None:
        p.kill()
    rc = p.wait()
    if output is not None:
        sink.close()
    return rc, seen


def _loopback(ip: str) -> bool:
    return ip.startswith("127.") or ip in ("::1", "::ffff:127.0.0.1") or ip.startswith("::ffff:127.")


@pytest.mark.ray
@pytest.mark.parametrize("workers", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_train_listens_on_loopback_only(tiny_pool, tmp_path, workers):
    rc, seen = listeners_during(["train", "--catalog", tiny_pool, "--sequences", "clear000", "--epochs", "1",
                                 "--set", f"storage.root={tmp_path / 'r'}", "--set", "tracking.enabled=false",
                                 "--set", "preprocessing.n_points=128", "--set", f"train.num_workers={workers}",
                                 "--set", f"train.cpus_per_worker={1.0 / workers}"])
    assert rc == 0
    assert any("RayTrainWorker" in who or "init_loopback" in who for who in seen.values()) or seen
    wild = {k: v for k, v in seen.items() if not _loopback(k[0])}
    assert not wild, f"listeners not on the loopback: {wild}"


# ---------------------------------------------------------------------------------------------
# one line for every failure a user can cause
# ---------------------------------------------------------------------------------------------
def test_out_of_range_points_and_poses_rejected_at_read_time(tmp_path):
    from tests.helpers import write_fake_sequence

    root = write_fake_sequence(tmp_path / "d", "s0", n_frames=3)
    scan = root / "sequences" / "s0" / "velodyne" / "000001.bin"
    pts = read_scan(scan)
    pts[7, 0] = 3e38
    write_scan(root, "s0", 1, pts)
    with pytest.raises(DataError, match=r"000001\.bin: point 7 has coordinate 3e\+38"):
        read_scan(scan)
    pose_file = root / "poses" / "s0.txt"
    lines = pose_file.read_text().splitlines()
    lines[1] = " ".join(["1e300"] + lines[1].split()[1:])
    pose_file.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"s0\.txt, line 2: pose value 1e\+300 is out of range"):
        load_poses_file(pose_file)


def test_unreadable_files_are_one_line(tmp_path):
    from activelo_dist.config import load_config
    from activelo_dist.data.kitti import KittiSequence
    from tests.helpers import write_fake_sequence

    root = write_fake_sequence(tmp_path / "d", "s0", n_frames=3)
    scan = root / "sequences" / "s0" / "velodyne" / "000002.bin"
    scan.unlink()
    scan.mkdir()  # a directory where a scan file should be (IsADirectoryError)
    with pytest.raises(DataError, match=r"000002\.bin: not a regular file \(a folder\)"):
        KittiSequence(root, "s0").load_scan(2)
    pose_file = root / "poses" / "s0.txt"
    pose_file.unlink()
    pose_file.mkdir()
    with pytest.raises(DataError, match=r"s0\.txt: cannot read"):
        load_poses_file(pose_file)
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_bytes(b"itss:\n  u: \xff\xfe\n")
    with pytest.raises(ConfigError, match="bad.yaml: not UTF-8"):
        load_config([bad_yaml])
    assert "bad.yaml: not UTF-8" in one_error_line(cli("itss", "--config", bad_yaml, "--out", tmp_path / "s.json"))


def test_baseline_goes_on_past_a_bad_sequence_and_fails_when_all_fail(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    root = cat.parent
    common = ["--catalog", cat, "--split", "test", "--set", f"storage.root={tmp_path / 'r'}",
              "--set", "evaluation.parallel=local", "--set", "evaluation.plots=false"]
    pts = read_scan(root / "sequences" / "test_dyn0" / "velodyne" / "000004.bin")
    pts[0, :3] = 3e38
    write_scan(root, "test_dyn0", 4, pts)
    r = cli("baseline", "--method", "icp-po2po", "--out", tmp_path / "one.json", *common)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / "one.json").read_text())
    assert "000004.bin" in res["sequences"]["test_dyn0"]["error"]
    assert res["sequences"]["test_s1_0"]["error"] is None and res["groups"]["snowy_1"]["rpe_t"] is not None
    assert any(ln.startswith("failed: test_dyn0:") for ln in r.stderr.splitlines())
    for sid in ("test_s1_0", "test_s2_0"):
        write_scan(root, sid, 4, pts)
    r = cli("baseline", "--method", "icp-po2po", "--out", tmp_path / "all.json", *common)
    assert "every sequence failed" in one_error_line(r)
    assert json.loads((tmp_path / "all.json").read_text())["n_failed"] == 3


def test_a_checkpoint_that_is_not_ours_fails_up_front(tiny_pool, tmp_path):
    import torch

    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    out = tmp_path / "e.json"
    msg = one_error_line(cli("evaluate", "--checkpoint", tmp_path / "other.pt", "--catalog", tiny_pool,
                             "--out", out, "--set", f"storage.root={tmp_path / 'r'}"))
    assert "not an activelo checkpoint" in msg and not out.exists()


# ---------------------------------------------------------------------------------------------
# credentials never shown
# ---------------------------------------------------------------------------------------------
SECRET_URI = "http://alice:s3cr3t-pw@127.0.0.1:9/"  # discard port on the loopback: refused at once


def test_itss_runs_preflight_and_the_password_is_not_printed(tiny_pool, tmp_path):
    r = cli("itss", "--catalog", tiny_pool, "--out", tmp_path / "s.json", "--local", "--u", 1,
            "--set", "itss.n_intervals=1", "--set", f"storage.root={tmp_path / 'r'}",
            env={"ACTIVELO_MLFLOW_URI": SECRET_URI})
    msg = one_error_line(r)
    # the user info went to MLflow's credential variables: the URI is shown without it
    assert "preflight failed" in msg and "'http://127.0.0.1:9/'" in msg and "alice" not in msg
    assert "s3cr3t" not in r.stderr + r.stdout
    assert not (tmp_path / "r" / "features").exists() and not (tmp_path / "features.parquet").exists()


def test_mlflow_params_and_logs_are_redacted(tmp_path, monkeypatch):
    import logging

    from mlflow.tracking import MlflowClient

    from activelo_dist.config import flat_params, load_config
    from activelo_dist.pipeline.state import RunState
    from activelo_dist.pipeline.tracking import Tracker
    from activelo_dist.redact import RedactingFormatter

    db = f"sqlite:///{tmp_path / 'm.db'}"
    monkeypatch.setenv("ACTIVELO_MLFLOW_URI", db)
    cfg = load_config([], [f"storage.root={tmp_path}", f"storage.mlflow_uri={SECRET_URI}",
                           "ray.address=ray://bob:hunter2@10.0.0.1:10001"])
    assert "s3cr3t" not in json.dumps(flat_params(cfg)) and "hunter2" not in json.dumps(flat_params(cfg))
    state = RunState("random", 0, "random-s0")
    run_id = Tracker(cfg, state, lambda: None).start("random", 0)
    params = MlflowClient(tracking_uri=db).get_run(run_id).data.params
    assert params["storage.mlflow_uri"] == "http://alice:***@127.0.0.1:9/"
    assert not any("s3cr3t" in v or "hunter2" in v for v in params.values())
    rec = logging.LogRecord("activelo_dist.x", logging.WARNING, __file__, 1, "cannot reach %s", (SECRET_URI,), None)
    assert "s3cr3t" not in RedactingFormatter("%(message)s").format(rec)


# ---------------------------------------------------------------------------------------------
# frame names and sequence ids
# ---------------------------------------------------------------------------------------------
def test_two_files_for_one_frame_and_loose_names_are_errors(tmp_path):
    from activelo_dist.data.catalog import build_catalog
    from tests.helpers import write_fake_sequence

    root = write_fake_sequence(tmp_path / "d", "s0", n_frames=4)
    velo = root / "sequences" / "s0" / "velodyne"
    (velo / "1.bin").write_bytes((velo / "000001.bin").read_bytes())
    with pytest.raises(DataError, match=r"000001\.bin and 1\.bin both name frame 1"):
        build_catalog(root)
    (velo / "1.bin").unlink()
    for f in range(4):
        (velo / f"{f:06d}.bin").rename(velo / f"{f}.bin")
    with pytest.raises(DataError, match=r"'0\.bin' is not NNNNNN\.bin .*000000\.bin"):
        build_catalog(root)


def test_sequence_ids_with_separators_or_dotdot_are_refused(tmp_path):
    from activelo_dist.data.catalog import make_catalog
    from activelo_dist.data.preprocess import PreprocessParams, ScanCache

    for bad in ("../../outside", "a/b", "..", "x..y", ""):
        with pytest.raises(DataError, match="is not allowed"):
            make_catalog([dict(sequence_id=bad, root="/r", n_frames=3, n_scans=3, length_m=2.0)])
    with pytest.raises(DataError, match="is not allowed"):
        ScanCache(tmp_path / "c", PreprocessParams()).path("/r", "../../outside", 0)
    assert not (tmp_path / "outside").exists()
    make_catalog([dict(sequence_id=ok, root="/r", n_frames=3, n_scans=3, length_m=2.0) for ok in ("00", "snow_1-2.b")])


# ---------------------------------------------------------------------------------------------
# strict config types
# ---------------------------------------------------------------------------------------------
def test_strict_config_types_and_empty_root(tmp_path):
    from activelo_dist.config import load_config

    with pytest.raises(ConfigError, match=r"'itss\.u' must be int, got bool True"):
        load_config([], ["itss.u=true"])
    with pytest.raises(ConfigError, match=r"'storage\.root': must not be empty"):
        load_config([], ["storage.root="])
    with pytest.raises(ConfigError, match=r"'data\.strict' must be bool, got int 1"):
        load_config([], ["data.strict=1"])
    with pytest.raises(ConfigError, match=r"'train\.lr' must be float, got str"):
        load_config([], ["train.lr='0.1'"])
    cfg = load_config([], ["train.lr=1", "itss.u=3", "train.betas=[0.9, 0.99]"])  # ints are floats; lists tuples
    assert cfg.train.lr == 1.0 and cfg.itss.u == 3
    assert "itss.u" in one_error_line(cli("itss", "--out", tmp_path / "s.json", "--set", "itss.u=true"))


# ---------------------------------------------------------------------------------------------
# a command to check a pool before a long job
# ---------------------------------------------------------------------------------------------
def test_data_validate_names_the_bad_scan_and_exits_1(tiny_pool, tmp_path):
    cat = copy_pool(tiny_pool, tmp_path / "pool")
    r = cli("data", "validate", cat)
    assert r.returncode == 0 and "8 of 8 sequences ok, 0 bad" in r.stdout, r.stdout + r.stderr
    bad = cat.parent / "sequences" / "snow001" / "velodyne" / "000005.bin"
    bad.write_bytes(bad.read_bytes()[:-3])
    r = cli("data", "validate", cat, "--out", tmp_path / "report.json")
    assert r.returncode == 1
    bad_lines = [ln for ln in r.stdout.splitlines() if ln.startswith("BAD ")]
    assert len(bad_lines) == 1 and "snow001" in bad_lines[0] and "000005.bin" in bad_lines[0]
    assert "7 of 8 sequences ok, 1 bad" in r.stdout
    assert one_error_line(r).startswith("error:")
    rep = json.loads((tmp_path / "report.json").read_text())
    assert rep["n_bad"] == 1 and rep["written_by"] == "activelo data validate"
    r = cli("data", "catalog", cat.parent, "--out", tmp_path / "c2.parquet", "--validate")
    assert r.returncode == 1 and any("snow001" in ln for ln in r.stdout.splitlines() if ln.startswith("BAD "))
    assert (tmp_path / "c2.parquet").is_file()


# ---------------------------------------------------------------------------------------------
# a quiet console (and the listeners of a whole `activelo run`)
# ---------------------------------------------------------------------------------------------
RUN_CFG = TINY_LOOP_CONFIG.replace("{experiment}", "quiet")


@pytest.mark.slow
@pytest.mark.ray
def test_run_is_quiet_loopback_only_and_paths_are_not_doubled(tiny_pool, tmp_path):
    root = tmp_path / "quiet"  # named after the experiment, like runs/quickstart
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(RUN_CFG.format(root=root, catalog=tiny_pool))
    rc, seen = listeners_during(["run", "--config", cfg], timeout=600, output=tmp_path / "console.txt")
    text = (tmp_path / "console.txt").read_text()
    assert rc == 0, text[-3000:]
    assert not {k: v for k, v in seen.items() if not _loopback(k[0])}
    out = text.splitlines()
    assert len(out) <= 60, text
    assert not any("pid=" in ln or "ray.init" in ln or "INFO" in ln for ln in out), text
    assert any("round 1/1" in ln and "train" in ln for ln in out)  # the progress display
    summary = root / "summary.json"
    assert f"summary: {summary}" in out
    assert "| ActiveLO (n=1) |" in text and summary.is_file() and not (root / "runs").exists()
    log = (root / "run.log").read_text()
    assert "TrainController" in log or "pid=" in log  # Ray's output went to the log file
