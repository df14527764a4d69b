"""Job: the whole active loop (every strategy × seed of the config) on the cluster.

    ray job submit --runtime-env deploy/runtime_env.yaml -- python jobs/active_loop.py --config configs/cluster.yaml
"""

import sys

from _common import job_parser, load_checked_config, run_job


def main(argv=None) -> dict:
    args = job_parser(__doc__.splitlines()[0]).parse_args(argv)
    cfg = load_checked_config(args)
    from activelo_dist.pipeline.job import run_active_loop

    return run_active_loop(cfg)


if __name__ == "__main__":
    sys.exit(run_job(main))
