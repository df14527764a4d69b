"""Fault tolerance of training: a Ray Train worker SIGKILLed mid-run (a real process, found and
killed from outside); Ray Train restarts the worker group from the last epoch checkpoint
(FailureConfig) and the round completes."""

import threading
import time

import psutil
import pytest

from tests.test_train import _cfg, pool  # noqa: F401  (the module-scoped synthetic pool fixture)

pytestmark = [pytest.mark.ray, pytest.mark.slow]


def _my_train_workers(ray) -> list[psutil.Process]:
    """RayTrainWorker processes of THIS test session's cluster (children of its raylet)."""
    from ray._private import ray_constants

    node = ray._private.worker._global_node
    raylet = node.all_processes[ray_constants.PROCESS_TYPE_RAYLET][0].process.pid
    out = []
    for p in psutil.Process(raylet).children(recursive=True):
        try:
            if "RayTrainWorker" in " ".join(p.cmdline()) or p.name().startswith("ray::RayTrainWor"):
                out.append(p)
        except psutil.Error:
            continue
    return out


def test_worker_killed_mid_run_resumes_from_checkpoint(ray_local, pool, tmp_path):  # noqa: F811
    from activelo_dist.pipeline.train import train_model

    root, catalog = pool
    cfg = _cfg(tmp_path, "train.max_failures=2")
    epochs = 40
    result: dict = {}

    def run():
        try:
            result["res"] = train_model(cfg, catalog, ["a", "b"], epochs, None, run_name="fault")
        except BaseException as exc:  # surfaced below
            result["exc"] = exc

    th = threading.Thread(target=run)
    th.start()
    ckpt_dir = cfg.root_path() / "ray_results" / "fault"
    killed = None
    deadline = time.time() + 400
    while th.is_alive() and time.time() < deadline and killed is None:
        n_ckpt = len(list(ckpt_dir.glob("checkpoint_*"))) if ckpt_dir.is_dir() else 0
        workers = _my_train_workers(ray_local)
        if n_ckpt >= 3 and workers:
            killed = workers[0]
            killed.kill()  # SIGKILL
            break
        time.sleep(0.05)
    th.join(timeout=600)
    assert killed is not None, f"no worker to kill (training ended first?): {result}"
    assert "exc" not in result, repr(result.get("exc"))
    res = result["res"]
    # the round completed: every epoch done, from one continuous model (global epoch counter)
    assert res.global_epoch == epochs
    assert not psutil.pid_exists(killed.pid) or killed.status() == psutil.STATUS_ZOMBIE
    # the model's record holds every epoch exactly once: nothing lost, nothing repeated
    assert [h["global_epoch"] for h in res.history] == list(range(1, epochs + 1))
