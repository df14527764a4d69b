"""Large pools end to end: N tiny sequences through catalog, ITSS features, selection, AIS scoring
and one driver round's bookkeeping, with wall time, sequences/s, driver peak RSS and the fixed
cost per sequence of every stage.

    python benchmarks/perf/pool_scale.py --sizes 1000,10000 --work /work/scratch13/pool_scale

The pool: ``--scans`` scans of ~``--points`` points per sequence in the KITTI layout, N tiny
sequences replicating a few ray-cast-free base scenes (``activelo_dist/data/synth/replicated.py``:
scans hard-linked, so the pool costs inodes, not bytes; every sequence has its own perturbed
poses, hence its own s_o and speed). Every stage runs in a fresh process (the
stage's "driver"), so its peak RSS and CPU time are its own:

- catalog:   ``activelo data catalog ROOT --out ROOT/catalog --shard-rows S`` (a sharded catalog;
             every later stage reads the folder)
- validate:  the run's pool check (``pipeline.validate_job.quarantine_pool``, Ray Data)
- features:  ``pipeline.features.compute_features_to_file`` on local Ray (Ray Data, 2 CPUs; blocks streamed into the features file)
- selection: ``pipeline.itss.run_itss`` on the cached features (exact reduction, MLflow logging)
- scoring:   ``pipeline.scoring.score_sequences`` over the whole pool (Ray Data actor pool),
             with an untrained net's checkpoint
- round:     one driver round's bookkeeping (``ActiveLoop.select`` on the scores: rank, state
             write, MLflow logging of the round)

Fixed cost per sequence: driver = driver CPU seconds / N; worker = (CPU seconds of the Ray
processes during the stage − the per-scan work) / N, where the per-scan work is measured inside
this process on a sample of sequences (CPU seconds of ``sequence_features`` / of the scorer, no
Ray); ``…_wall_bound`` uses wall × CPUs instead (an upper bound on a shared machine). The last
stdout line is one JSON object (name → value, units in the names).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

from activelo_dist.data.synth.replicated import make_pool  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
STAGES = ("catalog", "validate", "features", "selection", "scoring", "round")
logger = logging.getLogger("pool_scale")


# ---------------------------------------------------------------------------------------------
# one stage in this process (the stage's driver)
# ---------------------------------------------------------------------------------------------
def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class ClusterCpu:
    """CPU seconds of this process's descendants (raylet, GCS, Ray workers) during a stage.

    The machine is shared, so wall time × CPUs overstates a stage's worker time whenever other
    jobs run; CPU time does not. Descendants are sampled every 0.25 s (a worker that exits
    keeps its last sample); processes alive at ``start`` count from their CPU at that moment.
    """

    def __init__(self, period_s: float = 0.25):
        import threading

        import psutil

        self._psutil, self._period = psutil, period_s
        self._first: dict[int, float] = {}
        self._last: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self, first: bool = False) -> None:
        for proc in self._psutil.Process().children(recursive=True):
            try:
                t = proc.cpu_times()
            except (self._psutil.NoSuchProcess, self._psutil.AccessDenied):
                continue
            cpu = t.user + t.system
            self._first.setdefault(proc.pid, cpu if first else 0.0)
            self._last[proc.pid] = cpu

    def _run(self) -> None:
        while not self._stop.wait(self._period):
            self._sample()

    def start(self) -> ClusterCpu:
        self._sample(first=True)
        self._thread.start()
        return self

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        self._sample()
        return float(sum(self._last[p] - self._first.get(p, 0.0) for p in self._last))


def _config(work: Path, overrides: list[str]):
    from activelo_dist.config import load_config

    return load_config([], [f"storage.root={work / 'root'}", f"data.catalog={work / 'pool' / 'catalog'}",
                            "ray.num_cpus=2", "itss.u=6", "ais.h=5", *overrides])


def _stage_validate(cfg, work: Path, n: int) -> dict:
    """The run's pool check (job.prepare_catalog): quarantine on Ray Data workers."""
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.pipeline.ray_utils import init_ray
    from activelo_dist.pipeline.validate_job import quarantine_pool

    init_ray(cfg.ray)
    catalog = read_catalog(cfg.catalog_path())
    cluster = ClusterCpu().start()
    cpu0, t0 = _cpu_s(), time.perf_counter()
    good, report = quarantine_pool(catalog, strict=False, point_columns=cfg.data.point_columns, use_ray=True)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    return {"wall_s": wall, "driver_cpu_s": cpu, "cluster_cpu_s": cluster.stop(), "worker_cpus": cfg.ray.num_cpus,
            "scan_work_s": 0.0, "good": good.num_rows, "quarantined": len(report)}


def _stage_features(cfg, work: Path, n: int) -> dict:
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.data.features_io import feature_params_from_config
    from activelo_dist.pipeline.features import cache_key, compute_features_to_file
    from activelo_dist.pipeline.itss import pool_rows
    from activelo_dist.pipeline.ray_utils import init_ray

    init_ray(cfg.ray)
    catalog = read_catalog(cfg.catalog_path())
    pool = pool_rows(catalog, cfg.itss.domain, str(cfg.catalog_path()))
    params = feature_params_from_config(cfg.itss, cfg.data)
    cluster = ClusterCpu().start()
    cpu0, t0 = _cpu_s(), time.perf_counter()
    # as run_itss computes them: streamed into the cache file, the driver keeps its columns only
    table = compute_features_to_file(pool, params, work / "itss" / "features.parquet", cache_key(pool, params),
                                     use_ray=True, ray_cfg=cfg.ray)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    cluster_cpu = cluster.stop()
    per_seq = _features_work_per_sequence(pool, params)
    errors = int(sum(1 for e in table.column("error").to_pylist() if e))
    return {"wall_s": wall, "driver_cpu_s": cpu, "cluster_cpu_s": cluster_cpu, "worker_cpus": cfg.ray.num_cpus,
            "scan_work_s": per_seq * table.num_rows, "scan_work_per_seq_ms": 1e3 * per_seq, "rows": table.num_rows,
            "errors": errors}


def _features_work_per_sequence(pool, params, k: int = 40) -> float:
    """CPU seconds of ``sequence_features`` per sequence, in this process (no Ray)."""
    from activelo_dist.data.features_io import sequence_features

    d = pool.slice(0, k + 2).select(["root", "sequence_id"]).to_pydict()
    sequence_features(d["root"][0], d["sequence_id"][0], params)  # warm-up
    t0 = time.process_time()
    for root, sid in zip(d["root"][2:], d["sequence_id"][2:], strict=True):
        sequence_features(root, sid, params)
    return (time.process_time() - t0) / max(1, len(d["root"]) - 2)


def _stage_selection(cfg, work: Path, n: int) -> dict:
    from activelo_dist.pipeline.itss import run_itss

    cpu0, t0 = _cpu_s(), time.perf_counter()
    res = run_itss(cfg, cfg.catalog_path(), cfg.itss.u, work / "itss" / "selection.json", use_ray=True)
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    if not res.features_reused:
        raise RuntimeError("selection stage recomputed the features (cache key mismatch)")
    return {"wall_s": wall, "driver_cpu_s": cpu, "selected": len(res.selected), "pool_size": res.pool_size,
            "solve_s": res.solve_seconds}


def _checkpoint(cfg, work: Path) -> Path:
    import torch

    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.pipeline.train import save_checkpoint

    ckpt = work / "ckpt"
    if not (ckpt / "model.pt").is_file():
        ckpt.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(0)
        model = build_model(cfg.model)  # untrained: enough to measure the overheads
        save_checkpoint(ckpt, model, torch.optim.Adam(model.parameters()), model_params(cfg.model), {}, 0, [])
    return ckpt


def _scan_work_per_sequence(cfg, ckpt: Path, catalog, k: int = 32) -> float:
    """CPU seconds of pure scoring work per sequence, in this process (no Ray, no disk cache; torch
    runs one thread, so process time is the work even when other jobs share the cores). The
    sequences come in batches of the job's size (``rows_per_batch``), as an actor gets them."""
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.features import rows_per_batch
    from activelo_dist.pipeline.scoring import scorer_kwargs

    kw = scorer_kwargs(cfg, str(ckpt), 0, 0)
    kw["cache_root"] = None
    scorer = SequenceScorer(**kw, stride=cfg.ais.pair_stride, max_pairs=cfg.ais.max_pairs_per_sequence)
    per_batch = rows_per_batch(catalog, cfg.ais.pair_stride, cfg.ais.max_pairs_per_sequence, cfg.ais.batch_size)
    warm = min(per_batch, 2)
    sub = catalog.slice(0, k + warm).select(["root", "sequence_id"]).to_pydict()
    scorer({c: np.asarray(v[:warm]) for c, v in sub.items()})  # warm-up (torch, open3d)
    t0 = time.process_time()
    for s in range(warm, len(sub["root"]), per_batch):
        scorer({c: np.asarray(v[s:s + per_batch]) for c, v in sub.items()})
    return (time.process_time() - t0) / max(1, len(sub["root"]) - warm)


def _stage_scoring(cfg, work: Path, n: int) -> dict:
    import pyarrow.compute as pc

    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.pipeline.ray_utils import init_ray
    from activelo_dist.pipeline.scoring import score_sequences, write_scores

    ckpt = _checkpoint(cfg, work)
    catalog = read_catalog(cfg.catalog_path())
    per_seq = _scan_work_per_sequence(cfg, ckpt, catalog)
    init_ray(cfg.ray)
    ids = catalog.filter(pc.equal(catalog.column("split"), "pool")).column("sequence_id").to_pylist()
    cluster = ClusterCpu().start()
    cpu0, t0 = _cpu_s(), time.perf_counter()
    table = score_sequences(cfg, str(ckpt), catalog, ids, 0, seed=0, num_actors=cfg.ais.num_actors)
    write_scores(table, work / "scores_round00.parquet")
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    cluster_cpu = cluster.stop()
    n_pairs = int(pc.sum(table.column("n_pairs")).as_py())
    return {"wall_s": wall, "driver_cpu_s": cpu, "cluster_cpu_s": cluster_cpu,
            "worker_cpus": cfg.ais.num_actors * cfg.ais.cpus_per_actor,
            "scan_work_s": per_seq * len(ids), "scan_work_per_seq_ms": 1e3 * per_seq, "rows": table.num_rows,
            "pairs": n_pairs}


def _stage_round(cfg, work: Path, n: int) -> dict:
    """One round's driver bookkeeping: S_init in the state, rank the scores, add the top h, persist, log."""
    from activelo_dist.pipeline.loop import ActiveLoop

    sel = json.loads((work / "itss" / "selection.json").read_text())
    run_dir = work / "root" / "runs" / "scale" / "activelo-s0"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    cpu0, t0 = _cpu_s(), time.perf_counter()
    loop = ActiveLoop(cfg, cfg.catalog_path(), "activelo", 0, run_dir)
    tracker = loop._tracker()
    tracker.start("activelo", 0)
    from activelo_dist.pipeline.state import SelectionEntry

    loop.state.selected = [SelectionEntry(s, 0, "itss", sel["scores"][s]) for s in sel["selected"]]
    tracker.log_selection(0, loop.state.selected_json())
    loop._mark("init")
    rec = loop.state.round_record(0)
    rec["scores_path"] = str(work / "scores_round00.parquet")
    t_sel = time.perf_counter()
    loop.select(0)  # read scores, rank, top h, log the selection, write the state
    tracker.log_round(0, {"n_selected": len(loop.state.selected), "budget_pct": loop.budget_pct(),
                          **loop._cost_metrics(0)})
    n_remaining = len(loop.remaining_ids())
    wall, cpu = time.perf_counter() - t0, _cpu_s() - cpu0
    return {"wall_s": wall, "driver_cpu_s": cpu, "select_s": time.perf_counter() - t_sel,
            "selected": len(loop.state.selected), "remaining": n_remaining,
            "state_kb": loop.state_path.stat().st_size / 1024.0}


def real_scan_work(kitti_root: Path, sequences: list[str], overrides: list[str]) -> dict:
    """Per-pair work on real KITTI scans, in this process: s_o of one pair (features), one scored
    pair (preprocessing + 1 + c forward passes, default config) and one sequence's validation."""
    import tempfile

    from activelo_dist.config import load_config
    from activelo_dist.data.catalog import build_catalog
    from activelo_dist.data.features_io import feature_params_from_config, sequence_features
    from activelo_dist.data.validate import check_sequence
    from activelo_dist.model.scoring import SequenceScorer
    from activelo_dist.pipeline.scoring import scorer_kwargs

    cfg = load_config([], [f"storage.root={tempfile.mkdtemp(prefix='pool_scale_real_')}", *overrides])
    params = feature_params_from_config(cfg.itss, cfg.data)
    catalog = build_catalog(kitti_root, sequence_ids=sequences)
    f_s, f_pairs, pts = 0.0, 0, 0
    for sid in sequences:
        t0 = time.process_time()
        r = sequence_features(kitti_root, sid, params)
        f_s += time.process_time() - t0
        f_pairs += r["n_scan_pairs"]
        pts += r["n_points"]
    ckpt = _checkpoint(cfg, Path(cfg.storage.root))
    kw = scorer_kwargs(cfg, str(ckpt), 0, 0)
    kw["cache_root"] = None
    scorer = SequenceScorer(**kw, stride=cfg.ais.pair_stride, max_pairs=cfg.ais.max_pairs_per_sequence)
    d = catalog.select(["root", "sequence_id"]).to_pydict()
    scorer({k: np.asarray(v[:1]) for k, v in d.items()})  # warm-up
    t0 = time.process_time()
    out = scorer({k: np.asarray(v) for k, v in d.items()})
    s_s = time.process_time() - t0
    t0 = time.process_time()
    for sid in sequences:
        check_sequence(kitti_root, sid, cfg.data.point_columns, "sample", 8)
    v_s = (time.process_time() - t0) / len(sequences)
    return {"real_points_per_scan": pts / max(1, f_pairs), "real_features_s_per_pair": f_s / max(1, f_pairs),
            "real_scoring_s_per_pair": s_s / max(1, int(np.sum(out["n_pairs"]))),
            "real_validate_s_per_seq": v_s}


def run_stage(stage: str, work: Path, n: int, overrides: list[str]) -> dict:
    cfg = _config(work, overrides)
    fn = {"validate": _stage_validate, "features": _stage_features, "selection": _stage_selection, "scoring": _stage_scoring,
          "round": _stage_round}[stage]
    out = fn(cfg, work, n)
    out["driver_peak_rss_mb"] = _peak_rss_mb()
    return out


# ---------------------------------------------------------------------------------------------
# the benchmark: a pool per size, every stage in its own process
# ---------------------------------------------------------------------------------------------
def _child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    for k in ("MLFLOW_TRACKING_URI", "ACTIVELO_MLFLOW_URI"):
        env.pop(k, None)
    return env


def _run_child(cmd: list[str], timeout_s: float) -> tuple[subprocess.CompletedProcess, float]:
    """Run a command; its output and wall time (its own figures come in its last stdout line)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_child_env(), cwd=REPO, text=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise RuntimeError(f"{' '.join(cmd)}: timed out after {timeout_s} s\n{err[-3000:]}") from None
    wall = time.perf_counter() - t0
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}\n{err[-3000:]}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err), wall


# The CLI in a child that reports its own peak RSS and CPU at exit (typer ends with SystemExit).
_CLI_WITH_USAGE = (
    "import atexit, json, resource, sys\n"
    "def _usage():\n"
    "    r = resource.getrusage(resource.RUSAGE_SELF)\n"
    "    sys.stderr.write('POOL_SCALE_USAGE ' + json.dumps({'cpu_s': r.ru_utime + r.ru_stime, 'rss_kb': r.ru_maxrss}) + '\\n')\n"
    "atexit.register(_usage)\n"
    "from activelo_dist.cli import main\n"
    "main()\n"
)


def _catalog_stage(pool: Path, n: int, shard_rows: int, timeout_s: float) -> dict:
    """``activelo data catalog`` in its own process (its own peak RSS and CPU)."""
    out = pool / "catalog"
    cmd = [sys.executable, "-c", _CLI_WITH_USAGE, "data", "catalog", str(pool), "--out", str(out),
           "--shard-rows", str(shard_rows)]
    cp, wall = _run_child(cmd, timeout_s)
    usage = json.loads(next(ln for ln in cp.stderr.splitlines() if ln.startswith("POOL_SCALE_USAGE "))[17:])
    return {"wall_s": wall, "driver_cpu_s": usage["cpu_s"], "driver_peak_rss_mb": usage["rss_kb"] / 1024.0,
            "shards": len(list(out.glob("*.parquet"))), "stdout_lines": cp.stdout.count("\n")}


def measure(n: int, work: Path, overrides: list[str], stages: list[str], shard_rows: int, timeout_s: float,
            n_scans: int, n_points: int) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    pool = work / "pool"
    res: dict[str, dict] = {}
    if not (pool / "_done").is_file():
        if pool.exists():
            shutil.rmtree(pool)
        t0 = time.perf_counter()
        make_pool(pool, n, n_scans, n_points)
        (pool / "_done").write_text(str(n))
        res["generate"] = {"wall_s": time.perf_counter() - t0}
        logger.info("N=%d: pool generated in %.1f s", n, res["generate"]["wall_s"])
    for stage in stages:
        if stage == "catalog":
            r = _catalog_stage(pool, n, shard_rows, timeout_s)
        else:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--stage", stage, "--work", str(work), "--n", str(n)]
            for o in overrides:
                cmd += ["--set", o]
            cp, wall_total = _run_child(cmd, timeout_s)
            r = json.loads(cp.stdout.strip().splitlines()[-1])
            r["process_wall_s"] = wall_total
        res[stage] = r
        logger.info("N=%d %s: %s", n, stage, json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}))
    return res


def _tag(n: int) -> str:
    e = int(round(np.log10(n)))
    return f"1e{e}" if 10 ** e == n else str(n)


def parse_log(text: str) -> dict[int, dict]:
    """The per-stage records of a run's stderr (``N=<n> <stage>: {json}`` lines)."""
    import re

    results: dict[int, dict] = {}
    for m in re.finditer(r"N=(\d+) (\w+): (\{.*\})", text):
        results.setdefault(int(m.group(1)), {})[m.group(2)] = json.loads(m.group(3))
    for m in re.finditer(r"N=(\d+): pool generated in ([\d.]+) s", text):
        results.setdefault(int(m.group(1)), {})["generate"] = {"wall_s": float(m.group(2))}
    return results


def summarise(results: dict[int, dict]) -> dict:
    """Flat name → value (units in the names) for every size and stage."""
    out: dict[str, float] = {}
    for n, res in sorted(results.items()):
        t = _tag(n)
        if "generate" in res:
            out[f"generate_{t}_s"] = round(res["generate"]["wall_s"], 2)
        for stage in STAGES:
            r = res.get(stage)
            if r is None:
                continue
            out[f"{stage}_{t}_s"] = round(r["wall_s"], 3)
            out[f"{stage}_{t}_seq_per_s"] = round(n / r["wall_s"], 1)
            out[f"{stage}_{t}_driver_peak_rss_mb"] = round(r["driver_peak_rss_mb"], 1)
            out[f"{stage}_{t}_driver_ms_per_seq"] = round(1e3 * r["driver_cpu_s"] / n, 4)
            if "worker_cpus" in r:
                # CPU time of the Ray processes (workers, raylet, GCS) beyond the scan work: robust to
                # other jobs on the machine; the wall-based figure (wall × CPUs) is an upper bound
                if "cluster_cpu_s" in r:  # (older logs: wall bound only)
                    overhead = (r["cluster_cpu_s"] - r["scan_work_s"]) / n
                    out[f"{stage}_{t}_worker_overhead_ms_per_seq"] = round(1e3 * overhead, 3)
                out[f"{stage}_{t}_worker_overhead_wall_bound_ms_per_seq"] = round(
                    1e3 * (r["wall_s"] * r["worker_cpus"] - r["scan_work_s"]) / n, 3)
                out[f"{stage}_{t}_scan_work_ms_per_seq"] = round(1e3 * r["scan_work_s"] / n, 3)
            if stage == "round":
                out[f"round_{t}_state_kb"] = round(r["state_kb"], 2)
    sizes = sorted(results)
    for stage in STAGES:
        have = [n for n in sizes if stage in results[n]]
        if len(have) >= 2:
            lo, hi = have[0], have[-1]
            tl, th = _tag(lo), _tag(hi)
            a, b = results[lo][stage], results[hi][stage]
            out[f"{stage}_rss_ratio_{th}_vs_{tl}"] = round(b["driver_peak_rss_mb"] / a["driver_peak_rss_mb"], 3)
            # marginal cost: what one more sequence adds (startup constants cancel)
            out[f"{stage}_marginal_wall_ms_per_seq"] = round(1e3 * (b["wall_s"] - a["wall_s"]) / (hi - lo), 4)
            out[f"{stage}_marginal_driver_ms_per_seq"] = round(1e3 * (b["driver_cpu_s"] - a["driver_cpu_s"]) / (hi - lo), 4)
    return out


def project(summary: dict, results: dict[int, dict], real: dict, pairs: int, n_target: float = 1e6,
            nodes: tuple[int, ...] = (10, 100), cpus_per_node: int = 16) -> dict:
    """Hours for ``n_target`` real-size sequences (``pairs`` pairs each) per stage on k × 16 CPUs.

    workers: n × (per-sequence real work + the measured per-sequence worker overhead) spread
    over every CPU; driver: n × the measured driver ms per sequence, serial (it does not shrink
    with nodes). The stage takes about the larger of the two (the driver streams while workers run).
    """
    per_seq_work = {"validate": real.get("real_validate_s_per_seq", 0.0),
                    "features": pairs * real.get("real_features_s_per_pair", 0.0),
                    "scoring": pairs * real.get("real_scoring_s_per_pair", 0.0)}
    out: dict[str, float] = {}
    for stage in STAGES:
        measured = [n for n in sorted(results) if stage in results[n]]
        if not measured:
            continue
        t = _tag(measured[-1])  # the largest pool this stage was measured at
        drv_ms = summary.get(f"{stage}_marginal_driver_ms_per_seq", summary[f"{stage}_{t}_driver_ms_per_seq"])
        driver_h = n_target * max(drv_ms, 0.0) / 1e3 / 3600
        ovh_ms = max(summary.get(f"{stage}_{t}_worker_overhead_ms_per_seq", 0.0), 0.0)
        worker_cpu_h = n_target * (per_seq_work.get(stage, 0.0) + ovh_ms / 1e3) / 3600
        out[f"proj_1e6_{stage}_driver_h"] = round(driver_h, 3)
        out[f"proj_1e6_{stage}_worker_cpu_h"] = round(worker_cpu_h, 2)
        for k in nodes:
            out[f"proj_1e6_{stage}_{k}x{cpus_per_node}cpu_h"] = round(max(driver_h, worker_cpu_h / (k * cpus_per_node)), 3)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1000,10000", help="comma-separated pool sizes N")
    ap.add_argument("--work", type=Path, default=Path("/tmp/pool_scale"), help="scratch folder (pools, stores)")
    ap.add_argument("--stages", default=",".join(STAGES))
    ap.add_argument("--scans", type=int, default=3, help="scans per sequence")
    ap.add_argument("--points", type=int, default=2000, help="points per scan")
    ap.add_argument("--shard-rows", type=int, default=10_000, help="rows per catalog shard")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per stage")
    ap.add_argument("--keep", action="store_true", help="keep the pools (default: delete when done)")
    ap.add_argument("--kitti", type=Path, help="real KITTI root: measure the per-pair scan work for the projection")
    ap.add_argument("--kitti-sequences", default="03,04,07", help="real sequences for that measurement")
    ap.add_argument("--real-pairs", type=int, default=35, help="pairs per real-size sequence in the 10^6 projection")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="config override (repeatable)")
    ap.add_argument("--from-log", type=Path, help="summarise the per-stage lines of an earlier run's stderr "
                    "(e.g. a run stopped before its last size) instead of running")
    ap.add_argument("--stage", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.stage is None else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if args.stage:  # child: one stage, one JSON line
        print(json.dumps(run_stage(args.stage, args.work, args.n, args.overrides)))
        return
    if args.from_log:
        results = parse_log(args.from_log.read_text())
    else:
        results = _run_sizes(args, ap)
    summary = summarise(results)
    if args.kitti:
        real = real_scan_work(args.kitti, args.kitti_sequences.split(","), [])
        summary.update({k: round(v, 5) for k, v in real.items()})
        summary.update(project(summary, results, real, args.real_pairs))
    harness.report(summary)


def _run_sizes(args, ap) -> dict[int, dict]:
    stages = [s for s in args.stages.split(",") if s]
    unknown = sorted(set(stages) - set(STAGES))
    if unknown:
        ap.error(f"unknown stages {unknown}; choose from {list(STAGES)}")
    stages = [s for s in STAGES if s in stages]
    results = {}
    for n in (int(float(s)) for s in args.sizes.split(",")):
        work = args.work / f"n{n}"
        try:
            results[n] = measure(n, work, args.overrides, stages, args.shard_rows, args.timeout, args.scans, args.points)
        finally:
            if not args.keep and work.exists():
                shutil.rmtree(work, ignore_errors=True)
    return results


if __name__ == "__main__":
    main()
