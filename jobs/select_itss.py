"""Job: ITSS initial selection (features in Ray Data, then the selection program) of u sequences."""

import sys

from _common import job_parser, load_checked_config, run_job


def main(argv=None) -> dict:
    p = job_parser(__doc__.splitlines()[0])
    p.add_argument("--catalog", default=None, help="catalog.parquet (default: data.catalog / <root>/pool/)")
    p.add_argument("--u", type=int, default=None, help="number of sequences to select (default: itss.u)")
    p.add_argument("--out", required=True, help="where to write the selection")
    args = p.parse_args(argv)
    cfg = load_checked_config(args)
    from activelo_dist.pipeline.itss import run_itss

    u = cfg.itss.u if args.u is None else args.u
    return run_itss(cfg, args.catalog or str(cfg.catalog_path()), u, args.out).to_json()


if __name__ == "__main__":
    sys.exit(run_job(main))
