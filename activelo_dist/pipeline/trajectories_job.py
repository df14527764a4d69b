"""``activelo data trajectories``: an odometry's trajectory of each pose-less sequence, on Ray Data.

catalog rows without a trajectory ──from_items──map(_estimate_row, one CPU, one task per
sequence)──► ``<root>/poses_est/<method>/<id>.txt`` (``data.trajectories.write_estimate``) and one
result row per sequence (frames, seconds, error) ──► the catalog rewritten with ``pose_source =
estimated:<method>`` and the estimate's ``length_m``.

Methods: ``kiss-icp`` (``data.baselines``, KISS-ICP's own pipeline) and ``net`` (a checkpoint of the
odometry net, ``--checkpoint``), through the evaluation's predictors. A sequence that fails is one
line naming it and keeps no file; the others go on.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from activelo_dist.config import Config
from activelo_dist.data.catalog import pose_sources, read_catalog, write_catalog
from activelo_dist.data.trajectories import METHODS, with_estimates, write_estimate
from activelo_dist.errors import ActiveLOError, ConfigError

logger = logging.getLogger(__name__)


def _estimate_row(row: dict) -> dict:
    """Ray Data UDF: one sequence → its estimate on disk and a result row (errors as rows)."""
    predictor, method = row["predictor"], row["method"]
    t0 = time.perf_counter()
    out = {"index": row["index"], "sequence_id": row["sequence_id"], "error": "", "n_frames": 0, "length_m": float("nan"),
           "seconds": 0.0, "path": ""}
    try:
        T = np.asarray(predictor.predict(row["root"], row["sequence_id"]), dtype=np.float64)  # [n_scans, 4, 4]
        out["path"] = str(write_estimate(row["root"], row["sequence_id"], method, T, predictor.point_columns))
        p = T[:, :3, 3]
        out["n_frames"] = len(T)
        out["length_m"] = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
    except (ActiveLOError, ValueError, OSError, RuntimeError) as exc:
        out["error"] = f"sequence {row['sequence_id']} ({row['root']}): {exc}"
    out["seconds"] = time.perf_counter() - t0
    return out


def make_predictor(cfg: Config, method: str, checkpoint: str | Path | None):
    from activelo_dist.pipeline.evaluate import baseline_predictor, checkpoint_predictor

    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: expected one of {list(METHODS)}")
    if method == "net":
        if not checkpoint:
            raise ConfigError("--method net needs --checkpoint CKPT (a trained odometry net)")
        return checkpoint_predictor(cfg, checkpoint)
    if checkpoint:
        raise ConfigError("--checkpoint is for --method net")
    return baseline_predictor(cfg, method)


def estimate_trajectories(cfg: Config, catalog_path: str | Path, method: str, checkpoint: str | Path | None = None,
                          *, out_catalog: str | Path | None = None, all_sequences: bool = False,
                          use_ray: bool = True, concurrency: int | None = None, on_result=None) -> dict:
    """Estimate the trajectory of every catalog sequence without one (``all_sequences``: every
    sequence, ground truth or not; ground truth is never replaced) and rewrite the catalog.

    Returns ``{"catalog", "method", "n_estimated", "n_failed", "frames", "seconds", "frames_per_s",
    "sequences": [...]}``; ``on_result(row)`` is called as each sequence finishes.
    """
    catalog_path = Path(catalog_path)
    table = read_catalog(catalog_path)
    predictor = make_predictor(cfg, method, checkpoint)
    src = pose_sources(table)
    ids, roots = table.column("sequence_id").to_pylist(), table.column("root").to_pylist()
    todo = [i for i in range(len(ids)) if all_sequences or src[i] == "none" or src[i] == f"estimated:{method}"]
    rows = [{"index": i, "sequence_id": ids[i], "root": str(roots[i]), "method": method, "predictor": predictor}
            for i in todo]
    t0 = time.perf_counter()
    results: list[dict] = []
    if rows and use_ray:
        import ray

        from activelo_dist.pipeline.ray_utils import init_ray

        init_ray(cfg.ray)
        t0 = time.perf_counter()  # the wall time of the job, without starting Ray
        par = concurrency or max(1, min(len(rows), int(ray.cluster_resources().get("CPU", 1))))
        ds = ray.data.from_items(rows, override_num_blocks=len(rows)).map(_estimate_row, num_cpus=1, concurrency=par)
        for r in ds.select_columns(["index", "sequence_id", "error", "n_frames", "length_m", "seconds", "path"]).iter_rows():
            results.append(dict(r))
            if on_result:
                on_result(results[-1])
    else:
        for r in rows:
            results.append(_estimate_row(r))
            if on_result:
                on_result(results[-1])
    wall = time.perf_counter() - t0
    results.sort(key=lambda r: r["index"])
    ok = {r["sequence_id"]: r["length_m"] for r in results if not r["error"]}
    out_path = Path(out_catalog) if out_catalog else catalog_path
    if ok:
        new = with_estimates(table, method, ok)
        write_catalog(new, out_path, "activelo data trajectories")
    frames = int(sum(r["n_frames"] for r in results if not r["error"]))
    busy = float(sum(r["seconds"] for r in results))
    return {"catalog": str(out_path), "method": method, "n_estimated": len(ok),
            "n_failed": sum(1 for r in results if r["error"]), "n_skipped": len(ids) - len(todo), "frames": frames,
            "wall_seconds": wall, "frames_per_s_per_actor": frames / busy if busy > 0 else None,
            "sequences": [{k: v for k, v in r.items() if k != "index"} for r in results]}
