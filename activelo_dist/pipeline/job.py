"""The whole job of `activelo run`: the pool, the classical baselines, and every strategy × seed.

``run_active_loop`` checks the config, holds the storage root and starts the driver actor
(``LoopDriver``) on (local) Ray; the actor prepares the pool (generates the configured synthetic
pool when absent, quarantines bad sequences, checks the budget), evaluates the baselines once,
then runs Algorithm 1 (``pipeline/loop.py``) for every strategy over every seed, seed-major.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from activelo_dist.config import Config, config_to_dict
from activelo_dist.data.catalog import Catalog, read_catalog
from activelo_dist.errors import ConfigError
from activelo_dist.pipeline import protocol
from activelo_dist.pipeline.loop import ActiveLoop
from activelo_dist.pipeline.progress import PROGRESS_FILE, ProgressWriter
from activelo_dist.pipeline.reuse import evaluation_key
from activelo_dist.pipeline.state import run_name
from activelo_dist.pipeline.steps import flatten_eval
from activelo_dist.pipeline.strategies import get_strategy

logger = logging.getLogger(__name__)


def ensure_pool(cfg: Config, progress: ProgressWriter | None = None) -> Path:
    """The catalog path; generates the configured synthetic pool first when it is absent (its
    progress to ``progress``, then back to the pool phase)."""
    from activelo_dist.data.catalog import catalog_exists

    path = cfg.catalog_path()
    if catalog_exists(path):  # one parquet file or a folder of shards
        if cfg.data.synth_preset:  # a pool generated from an older preset version is refused, not reused
            from activelo_dist.pipeline.synth_job import check_pool_current

            check_pool_current(path, cfg.data.synth_preset)
        return path
    if not cfg.data.synth_preset:
        raise ConfigError(f"{path}: catalog not found and data.synth_preset is empty (nothing to generate)")
    from activelo_dist.pipeline.synth_job import generate_pool

    logger.info("catalog %s absent: generating the '%s' synthetic pool", path, cfg.data.synth_preset)
    out = Path(generate_pool(cfg.data.synth_preset, path.parent, cfg.data.synth_seed, cfg.ray.num_cpus,
                             cfg.data.kitti_poses, progress=progress, ray_cfg=cfg.ray))
    if progress is not None:
        progress.update(phase="pool", detail="check the sequences")
    return out


def prepare_catalog(cfg: Config, catalog_path: Path) -> Path:
    """Quarantine bad sequences (or fail at once with data.strict); returns the catalog to use."""
    from activelo_dist.data.catalog import write_catalog
    from activelo_dist.data.validate import write_quarantine_report
    from activelo_dist.pipeline.validate_job import quarantine_pool

    table = read_catalog(catalog_path)
    # large pools are checked on Ray Data workers, not one sequence after another on the driver
    good, report = quarantine_pool(table, strict=cfg.data.strict, point_columns=cfg.data.point_columns)
    out_dir = cfg.root_path() / "quarantine"
    write_quarantine_report(report, out_dir / "report.json")
    if not report:
        return catalog_path
    logger.warning("%d sequence(s) quarantined (see %s): %s", len(report), out_dir / "report.json",
                   ", ".join(f"{r['sequence_id']} ({r['reasons'][0]})" for r in report[:5]))
    return write_catalog(good, out_dir / "catalog.parquet")


def check_budget(cfg: Config, catalog_path: Path) -> None:
    """Impossible budgets fail before any work starts, naming the key to change."""
    catalog = Catalog.read(catalog_path)
    n_pool, n_dom = catalog.count("pool"), catalog.count("pool", cfg.itss.domain)
    if cfg.itss.u > n_pool:
        raise ConfigError(f"itss.u = {cfg.itss.u} is larger than the pool ({n_pool} sequences in {catalog_path})")
    uses_domain = any(not get_strategy(n).selects_all for n in cfg.strategy.names)  # ITSS and random_init
    if uses_domain and cfg.itss.u > n_dom:
        raise ConfigError(f"itss.u = {cfg.itss.u} but the pool has only {n_dom} sequences of domain "
                          f"'{cfg.itss.domain}' (itss.domain) to choose the initial set from")
    protocol.check_protocol(cfg, n_pool)


def run_baselines(cfg: Config, catalog_path: Path, progress: ProgressWriter | None = None) -> list[dict]:
    """The classical rows of Table I: every ``baselines.methods`` method on the test split, once.

    Results are kept under ``<storage.root>/baselines/`` keyed by the catalog and the evaluation
    settings, so a resumed or repeated job reuses them; each is logged as one MLflow run."""
    from activelo_dist.pipeline.evaluate import evaluate_baseline, write_result
    from activelo_dist.pipeline.tracking import log_baseline

    out = []
    tree = config_to_dict(cfg)  # keyed by the evaluation and the baseline settings
    key = evaluation_key({"evaluation": {**tree["evaluation"], "baselines": tree["baselines"]}}, catalog_path)
    for method in cfg.baselines.methods:  # names checked by run_active_loop before any work
        path = cfg.root_path() / "baselines" / f"{method}-{key}.json"
        if path.is_file():
            res = json.loads(path.read_text())
        else:
            if progress is not None:
                progress.update(run=f"baseline-{method}", phase="evaluate", detail=f"classical baseline {method}",
                                round=0, n_rounds=0)
            t0 = time.perf_counter()
            res = evaluate_baseline(cfg, method, catalog_path, split=cfg.evaluation.split,
                                    out_dir=path.with_suffix(""))
            res["wall_s"] = time.perf_counter() - t0
            write_result(res, path, "activelo run (baselines)")
            logger.info("baseline %s: %.0f s, avg t_rel %s", method, res["wall_s"], (res.get("avg") or {}).get("t_rel"))
        metrics = flatten_eval(res)
        log_baseline(cfg, method, metrics, path)
        out.append({"method": method, "result": str(path), "metrics": metrics})
    return out


class LoopDriver:
    """The driver actor: holds the pool state of every strategy × seed and runs them in turn."""

    def __init__(self, cfg_dict: dict):
        from activelo_dist.config import Config as _Config
        from activelo_dist.redact import RedactingFormatter

        handler = logging.StreamHandler()  # this actor's lines reach run.log / the driver: credentials masked
        handler.setFormatter(RedactingFormatter("%(levelname)s %(name)s: %(message)s"))
        logging.basicConfig(level=logging.INFO, handlers=[handler])
        self.cfg = _Config.model_validate(cfg_dict)

    def run(self) -> dict:
        cfg = self.cfg
        exp_dir = cfg.experiment_dir()
        progress = ProgressWriter(exp_dir / PROGRESS_FILE)
        progress.update(phase="pool", detail="generate or check the pool", run="", n_runs=0)
        catalog = prepare_catalog(cfg, ensure_pool(cfg, progress))
        check_budget(cfg, catalog)
        # every strategy over every seed; seed-major, so a stopped benchmark has whole seeds
        plan = [(name, seed) for seed in cfg.strategy.seeds for name in cfg.strategy.names]
        loops = [ActiveLoop(cfg, catalog, name, seed, exp_dir / run_name(name, seed), progress)
                 for name, seed in plan]
        progress.update(n_runs=len(loops), steps_total=sum(lp.planned_steps() for lp in loops),
                        steps_done=sum(len(lp.state.steps_done) for lp in loops))
        baselines = run_baselines(cfg, catalog, progress) if loops and loops[0].has_test else []
        results = []
        for i, loop in enumerate(loops):
            progress.update(run_index=i + 1, run=loop.state.run_name)
            results.append(loop.run())
        summary = {"experiment": cfg.tracking.experiment, "catalog": str(catalog), "runs": results,
                   "baselines": baselines}
        out = exp_dir / "summary.json"
        out.write_text(json.dumps(summary, indent=1, default=float))
        summary["summary_path"] = str(out)
        progress.update(phase="done", detail="", steps_done=progress.state.get("steps_total", 0))
        return summary


def run_active_loop(cfg: Config, on_wait=None) -> dict:
    """Entry point of `activelo run` and jobs/active_loop.py: the whole job on (local) Ray.

    ``on_wait()`` is called about twice a second while the driver actor works (the console's
    progress display reads ``<experiment dir>/progress.json`` then)."""
    import ray

    from activelo_dist.data.baselines import check_method
    from activelo_dist.pipeline.preflight import preflight
    from activelo_dist.pipeline.ray_utils import init_ray

    for name in cfg.strategy.names:
        get_strategy(name)  # unknown names fail before any work
    for method in cfg.baselines.methods:
        check_method(method)
    if "://" in cfg.storage.root:
        raise ConfigError(
            f"storage.root {cfg.storage.root!r}: the active loop keeps its pool, run state and checkpoints on a "
            "filesystem path; on a cluster mount the shared store on every node (NFS, a PVC, s3fs/gcsfuse) and "
            "set storage.root to that path (see docs/cluster.md)"
        )
    preflight(cfg)
    from activelo_dist.pipeline.lock import hold_root, release_root

    hold_root(cfg.root_path(), "activelo run")  # one writer per storage root, before any work
    try:
        init_ray(cfg.ray)
        cfg.root_path().mkdir(parents=True, exist_ok=True)
        actor_cls = ray.remote(num_cpus=0, max_restarts=0)(LoopDriver)
        driver = actor_cls.options(name=None).remote(config_to_dict(cfg))
        ref = driver.run.remote()  # type: ignore[attr-defined]  # ray's stubs type the ActorClass as LoopDriver
        while on_wait is not None and not ray.wait([ref], timeout=0.5)[0]:
            on_wait()
        return ray.get(ref)
    finally:
        release_root(cfg.root_path())
