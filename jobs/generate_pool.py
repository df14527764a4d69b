"""Job: generate a synthetic KITTI-layout pool (sequences + catalog.parquet) with Ray workers."""

import sys

from _common import job_parser, load_checked_config, run_job


def main(argv=None) -> dict:
    p = job_parser(__doc__.splitlines()[0])
    p.add_argument("--preset", default=None, help="synthetic preset (default: data.synth_preset)")
    p.add_argument("--out", default=None, help="output folder (default: the folder of the catalog)")
    p.add_argument("--seed", type=int, default=None, help="default: data.synth_seed")
    p.add_argument("--workers", type=int, default=None, help="parallel Ray tasks (default: the preset's)")
    args = p.parse_args(argv)
    cfg = load_checked_config(args)
    from activelo_dist.pipeline.synth_job import generate_pool

    preset = args.preset or cfg.data.synth_preset
    out = args.out or str(cfg.catalog_path().parent)
    seed = cfg.data.synth_seed if args.seed is None else args.seed
    catalog = generate_pool(preset, out, seed, args.workers, cfg.data.kitti_poses)
    return {"catalog": str(catalog), "preset": preset, "seed": seed}


if __name__ == "__main__":
    sys.exit(run_job(main))
