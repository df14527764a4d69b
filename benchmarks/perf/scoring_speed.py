"""AIS scoring throughput: pairs/s with 1 and 2 scoring actors (Ray Data actor pool), the ratio,
and a projection of scoring time for a pool of 1e6 sequences on N nodes.

    python benchmarks/perf/scoring_speed.py [--preset quickstart | --catalog POOL/catalog.parquet] [--repeats 3]

Runs on a local Ray cluster with 2 CPUs. Scores the pool sequences of the preset with a freshly
initialised net (the cost of scoring does not depend on the weights). The first pass warms the
preprocessed-scan cache and is not timed. Last stdout line: one JSON object.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="quickstart")
    ap.add_argument("--catalog", default="", help="score this existing pool instead of generating --preset")
    ap.add_argument("--max-pairs", type=int, default=0, help="ais.max_pairs_per_sequence (0 = all)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--augmentations", type=int, default=4)
    ap.add_argument("--pairs-per-sequence", type=int, default=35, help="for the 1e6 projection (benchmark pool: 35)")
    args = ap.parse_args()

    import torch

    from activelo_dist.config import load_config
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.model.net import build_model, model_params
    from activelo_dist.pipeline.ray_utils import init_ray
    from activelo_dist.pipeline.scoring import score_sequences
    from activelo_dist.pipeline.synth_job import generate_pool
    from activelo_dist.pipeline.train import save_checkpoint

    tmp = Path(tempfile.mkdtemp(prefix="scoring_bench_"))
    cfg = load_config(None, [f"storage.root={tmp}", f"ais.n_augmentations={args.augmentations}",
                             f"ais.max_pairs_per_sequence={args.max_pairs}"])
    init_ray(cfg.ray)
    if args.catalog:
        catalog_path = Path(args.catalog)
    else:
        catalog_path = generate_pool(args.preset, tmp / "pool", seed=0, workers=2,
                                     kitti_poses=cfg.data.kitti_poses)
    catalog = read_catalog(catalog_path)
    ids = [s for s, sp in zip(catalog.column("sequence_id").to_pylist(), catalog.column("split").to_pylist(),
                              strict=True) if sp == "pool"]
    torch.manual_seed(0)
    model = build_model(cfg.model)
    ckpt = tmp / "ckpt"
    ckpt.mkdir()
    save_checkpoint(ckpt, model, torch.optim.Adam(model.parameters()), model_params(cfg.model), {}, 0, [])

    score_sequences(cfg, str(ckpt), catalog, ids, 0, num_actors=2)  # warm the scan cache
    out: dict[str, float] = {}
    for n_actors in (1, 2):
        walls, pairs = [], 0
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            table = score_sequences(cfg, str(ckpt), catalog, ids, 0, num_actors=n_actors)
            walls.append(time.perf_counter() - t0)
            pairs = int(sum(table.column("n_pairs").to_pylist()))
        med = statistics.median(walls)
        out[f"actors{n_actors}_pairs_per_s"] = round(pairs / med, 2)
        out[f"actors{n_actors}_wall_s_median"] = round(med, 2)
    out["pairs"] = pairs
    out["ratio_2_vs_1"] = round(out["actors2_pairs_per_s"] / out["actors1_pairs_per_s"], 3)
    # per-pair cost of one actor-CPU (from the 2-actor run, which includes Ray Data overheads)
    cpu_s_per_pair = 2.0 / out["actors2_pairs_per_s"]
    out["cpu_s_per_pair"] = round(cpu_s_per_pair, 4)
    total_cpu_h = 1e6 * args.pairs_per_sequence * cpu_s_per_pair / 3600
    for nodes, cores in ((1, 16), (10, 16), (100, 16)):
        out[f"proj_1e6_seq_{nodes}x{cores}cpu_h"] = round(total_cpu_h / (nodes * cores), 2)
    harness.report(out)


if __name__ == "__main__":
    main()
