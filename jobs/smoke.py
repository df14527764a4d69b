"""Job: smoke test of a cluster: imports the package, checks storage/MLflow, prints the config."""

import sys

from _common import job_parser, load_checked_config, run_job


def main(argv=None) -> dict:
    cfg = load_checked_config(job_parser(__doc__.splitlines()[0]).parse_args(argv))
    import activelo_dist
    from activelo_dist.config import config_to_dict

    return {"activelo_dist": activelo_dist.__file__, "mlflow_uri": cfg.mlflow_uri(), "config": config_to_dict(cfg)}


if __name__ == "__main__":
    sys.exit(run_job(main))
