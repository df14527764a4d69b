"""Training throughput of the odometry net: plain torch vs Ray Train with 1 and 2 workers.

Same pairs, same model, same batch size, same threads per process. Measures (steady state, the
first epoch excluded: it reads the scan cache and builds the pyramid graphs once):

- plain single-process torch with 1 thread and with 2 threads (pairs/s)
- Ray Train (TorchTrainer, DDP/gloo) with 1 worker x 1 CPU and 2 workers x 1 CPU (pairs/s; plus
  the whole call's wall time including the trainer start)
- ratio Ray-2-workers / plain-2-threads (the brief's target: >= 0.85) and Ray-1 / plain-1
- inference pairs/s as evaluation runs it (one pair at a time, constant-velocity start, dense
  refinement, 1 thread), and the same net without the dense refinement (its cost)
- peak memory per Ray worker (``resource.getrusage`` max RSS inside the worker)

Usage::

    python benchmarks/perf/train_speed.py [--epochs 4] [--sequences 4] [--frames 41] [--catalog FILE --ids a,b]
        [--set model.refine_steps=1 ...]

The last stdout line is one JSON object.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def _scene(seed: int, n: int = 30000, extent: float = 40.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    k = n // 3
    parts = [np.c_[rng.uniform(-extent, extent, (k, 2)), rng.normal(-1.7, 0.01, k)]]
    nb = 30
    per = (n - k) // nb
    for _ in range(nb):
        c = rng.uniform(-0.8 * extent, 0.8 * extent, 2)
        s = np.r_[rng.uniform(1, 6, 2), rng.uniform(1.5, 6)]
        face = rng.integers(0, 5, per)
        u = rng.uniform(-0.5, 0.5, (per, 3))
        u[np.arange(per), np.array([0, 0, 1, 1, 2])[face]] = np.array([-0.5, 0.5, -0.5, 0.5, 0.5])[face]
        pts = u * s
        pts[:, :2] += c
        pts[:, 2] += -1.7 + s[2] / 2
        parts.append(pts)
    return np.vstack(parts)


def make_pool(root: Path, n_seq: int, n_frames: int) -> Path:
    """A small KITTI-layout pool: boxes on a ground plane, scanned along a gently curving path."""
    from activelo_dist.core.se3 import euler_to_rotation, make_se3, se3_inverse, transform_points
    from activelo_dist.data.catalog import make_catalog, sequence_row_from_disk, write_catalog
    from activelo_dist.data.kitti import write_scan, write_sequence_meta

    rows = []
    for s in range(n_seq):
        rng = np.random.default_rng(s)
        world = _scene(s)
        poses = [np.eye(4)]
        for _ in range(n_frames - 1):
            step = make_se3(euler_to_rotation([0, 0, rng.normal(0, 0.02)]), [rng.uniform(0.5, 1.2), 0.0, 0.0])
            poses.append(poses[-1] @ step)
        sid = f"bench{s:02d}"
        write_sequence_meta(root, sid, np.stack(poses))
        for f, P in enumerate(poses):
            p = transform_points(se3_inverse(P), world)
            r = np.linalg.norm(p, axis=1)
            p = p[(r > 1.0) & (r < 50.0)]
            p = p[rng.choice(len(p), min(8000, len(p)), replace=False)] + rng.normal(0, 0.01, (min(8000, len(p)), 3))
            write_scan(root, sid, f, np.c_[p, np.zeros(len(p))].astype(np.float32))
        rows.append(sequence_row_from_disk(root, sid))
    catalog = root / "catalog.parquet"
    write_catalog(make_catalog(rows), catalog)
    return catalog


def plain_pairs_per_s(cfg, rows: list[dict], epochs: int, threads: int) -> dict:
    """The same training loop as a Ray worker, in this process (no Ray, no DDP)."""
    import torch

    from activelo_dist.model.loss import loss_params
    from activelo_dist.model.net import OdometryNet, model_params
    from activelo_dist.model.pairs import PairLoader
    from activelo_dist.pipeline.train import augment_params, make_optimizer, scan_cache, train_step

    torch.set_num_threads(threads)
    torch.manual_seed(cfg.train.seed)
    params = model_params(cfg.model)
    from dataclasses import asdict

    model = OdometryNet(**asdict(params))
    opt = make_optimizer(model, cfg.train.lr, cfg.train.betas)
    lp = loss_params(cfg.train)
    loader = PairLoader(scan_cache(cfg), params, cfg.train.memory_cache_mb)
    bs = cfg.train.batch_size
    aug = augment_params(cfg.train)
    rates, losses = [], []
    for e in range(epochs):
        order = np.random.default_rng([cfg.train.seed, e, 0]).permutation(len(rows))
        rng = np.random.default_rng([cfg.train.seed, e, 0, 1])
        t0 = time.perf_counter()
        for s in range(0, len(rows), bs):
            batch = loader.batch_from_rows([rows[i] for i in order[s : s + bs]])
            losses.append(train_step(model, opt, batch, lp, aug, rng)["loss"])
        dt = time.perf_counter() - t0
        if e > 0:
            rates.append(len(rows) / dt)
    return {"pairs_per_s": float(np.mean(rates)), "loss_first": float(losses[0]), "loss_last": float(np.mean(losses[-5:]))}


def inference_pairs_per_s(cfg, rows: list[dict], repeats: int = 3) -> float:
    """Pairs/s of inference as evaluation runs it: one pair after another, each starting from the
    previous pair's motion (``model.init``), the target's k-d tree built once per scan, 1 thread."""
    import torch

    from activelo_dist.model.infer import predict_pairs, with_tree
    from activelo_dist.model.net import build_model
    from activelo_dist.pipeline.train import scan_cache

    torch.set_num_threads(1)
    cache = scan_cache(cfg)
    pairs = [(cache.get(r["root"], r["sequence_id"], r["frame_src"]), cache.get(r["root"], r["sequence_id"], r["frame_tgt"]))
             for r in rows[:48]]
    model = build_model(cfg.model).eval()
    cv = cfg.model.init == "constant_velocity"

    def run():
        T_last = None
        for a, b in pairs:
            b = with_tree(b)  # a new target scan: its tree is built once (as in predict_sequence)
            dense = [b] if "dense_xyz" in b else None
            T = predict_pairs(model, a["xyz"][None], b["xyz"][None], a["normals"][None], b["normals"][None], dense,
                              T_last[None] if (cv and T_last is not None) else None,
                              a["planarity"][None] if "planarity" in a else None)
            T_last = T[0]

    run()
    t0 = time.perf_counter()
    for _ in range(repeats):
        run()
    return repeats * len(pairs) / (time.perf_counter() - t0)


def ray_run(cfg, catalog, ids, epochs: int, workers: int, name: str) -> dict:
    from activelo_dist.pipeline.train import train_model

    cfg = cfg.model_copy(deep=True)
    cfg.train.num_workers = workers
    cfg.train.cpus_per_worker = 1.0
    t0 = time.perf_counter()
    res = train_model(cfg, catalog, ids, epochs, None, run_name=name)
    wall = time.perf_counter() - t0
    steady = res.history[1:]
    starts = [h["epoch_start_time"] for h in res.history]
    return {
        # epochs 2..n-1 from start to start: includes the checkpoint write and ray.train.report
        "pairs_per_s": float(sum(h["pairs"] for h in res.history[1:-1]) / (starts[-1] - starts[1])),
        "pairs_per_s_loop_only": float(np.mean([h["pairs"] / h["epoch_s"] for h in steady])),
        "compute_pairs_per_s_per_worker": float(np.mean([h["compute_pairs_per_s"] for h in steady])),
        "wall_s": wall,
        "peak_rss_mb_per_worker": float(max(h["maxrss_mb"] for h in res.history)),
        "loss_last": float(res.loss),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--epochs", type=int, default=5)
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=41)
    ap.add_argument("--catalog", default="")
    ap.add_argument("--ids", default="")
    ap.add_argument("--root", default="", help="storage root (default: a temporary folder)")
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from activelo_dist.config import load_config
    from activelo_dist.model.pairs import training_pairs
    from activelo_dist.pipeline.ray_utils import init_ray
    from activelo_dist.pipeline.train import scan_cache, warm_cache

    tmp = Path(tempfile.mkdtemp(prefix="activelo-train-speed-"))
    root = Path(args.root) if args.root else tmp / "runs"
    if args.catalog:
        catalog = Path(args.catalog)
        ids = [s for s in args.ids.split(",") if s] or None
    else:
        catalog = make_pool(tmp / "pool", args.sequences, args.frames)
        ids = None
    cfg = load_config(None, [f"storage.root={root}", "tracking.enabled=false", *args.overrides])
    rows = training_pairs(str(catalog), ids, cfg.train.pair_stride, cfg.train.max_pairs_per_sequence, cfg.data.point_columns)
    ids = sorted({r["sequence_id"] for r in rows})
    init_ray(cfg.ray)
    t0 = time.perf_counter()
    n_pre = warm_cache(scan_cache(cfg), rows)
    pre_s = time.perf_counter() - t0

    out = {"pairs": len(rows), "epochs": args.epochs, "n_points": cfg.preprocessing.n_points,
           "model": cfg.model.model_dump(), "batch_size": cfg.train.batch_size,
           "preprocessed_scans": n_pre, "preprocess_s": pre_s, "cpus": os.cpu_count()}
    load0 = os.getloadavg()[0]
    out["plain_1thread"] = plain_pairs_per_s(cfg, rows, args.epochs, 1)
    out["plain_2threads"] = plain_pairs_per_s(cfg, rows, args.epochs, 2)
    out["ray_1worker"] = ray_run(cfg, catalog, ids, args.epochs, 1, "speed-1w")
    out["ray_2workers"] = ray_run(cfg, catalog, ids, args.epochs, 2, "speed-2w")
    out["inference_pairs_per_s"] = inference_pairs_per_s(cfg, rows)
    # What the dense refinement costs: the same net without it (sample-to-sample levels only).
    cfg0 = cfg.model_copy(deep=True)
    cfg0.model.dense_iterations = 0
    out["inference_no_refinement_pairs_per_s"] = inference_pairs_per_s(cfg0, rows)
    for k in ("plain_1thread", "plain_2threads", "ray_1worker", "ray_2workers"):
        out[f"train_{k}_pairs_per_s"] = out[k]["pairs_per_s"]
    out["ratio_ray2_over_plain2threads"] = out["ray_2workers"]["pairs_per_s"] / out["plain_2threads"]["pairs_per_s"]
    out["ratio_ray1_over_plain1thread"] = out["ray_1worker"]["pairs_per_s"] / out["plain_1thread"]["pairs_per_s"]
    out["ratio_ray2_over_plain1thread"] = out["ray_2workers"]["pairs_per_s"] / out["plain_1thread"]["pairs_per_s"]
    out["loadavg_1min"] = [load0, os.getloadavg()[0]]
    for k in ("plain_1thread", "plain_2threads", "ray_1worker", "ray_2workers"):
        print(f"{k:16s} {out[k]['pairs_per_s']:7.1f} pairs/s", file=sys.stderr)
    harness.report(out)


if __name__ == "__main__":
    main()
