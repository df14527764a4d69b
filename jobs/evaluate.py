"""Job: evaluate a checkpoint on held-out sequences (t_rel %, r_rel deg/100 m, RPE)."""

import sys

from _common import job_parser, load_checked_config, run_job


def main(argv=None) -> dict:
    p = job_parser(__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="model checkpoint (directory or file)")
    p.add_argument("--catalog", default=None, help="catalog.parquet (default: data.catalog / <root>/pool/)")
    p.add_argument("--split", default="test", help="catalog split to evaluate on")
    p.add_argument("--out", default=None, help="folder for trajectories, metrics and plots")
    args = p.parse_args(argv)
    cfg = load_checked_config(args)
    from activelo_dist.pipeline.evaluate import evaluate_checkpoint

    catalog = args.catalog or str(cfg.catalog_path())
    return evaluate_checkpoint(cfg, args.checkpoint, catalog, split=args.split, out_dir=args.out)


if __name__ == "__main__":
    sys.exit(run_job(main))
