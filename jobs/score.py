"""Job: AIS scores (SRL, PIL, combined) of pool sequences under one checkpoint -> scores.parquet."""

import sys

from _common import job_parser, load_checked_config, parse_ids, run_job, unselected_pool_ids


def main(argv=None) -> dict:
    p = job_parser(__doc__.splitlines()[0])
    p.add_argument("--checkpoint", required=True, help="model checkpoint (directory or file)")
    p.add_argument("--catalog", default=None, help="catalog.parquet (default: data.catalog / <root>/pool/)")
    p.add_argument("--sequences", default="", help="a,b,c (default: every pool sequence not yet selected)")
    p.add_argument("--state", default=None, help="run state JSON whose selected sequences are left out")
    p.add_argument("--round", type=int, default=0, dest="round_idx")
    p.add_argument("--out", required=True, help="scores.parquet to write")
    args = p.parse_args(argv)
    cfg = load_checked_config(args)
    from activelo_dist.pipeline.scoring import score_pool

    catalog = args.catalog or str(cfg.catalog_path())
    ids = parse_ids(args.sequences) or unselected_pool_ids(catalog, args.state)
    table = score_pool(cfg, args.checkpoint, catalog, ids, args.round_idx, args.out)
    return {"scores": args.out, "n_sequences": table.num_rows, "round": args.round_idx}


if __name__ == "__main__":
    sys.exit(run_job(main))
