"""Compatibility names for code written against the old single driver module.

Algorithm 1 is ``pipeline/loop.py``; its steps ``pipeline/steps.py``; the run state
``pipeline/state.py``; reuse across runs ``pipeline/reuse.py``; the initial sets
``pipeline/initial_sets.py``; the job (pool, baselines, driver actor) ``pipeline/job.py``.
"""

from activelo_dist.pipeline.job import (
                                        LoopDriver,
                                        check_budget,
                                        ensure_pool,
                                        prepare_catalog,
                                        run_active_loop,
                                        run_baselines,
)
from activelo_dist.pipeline.loop import ActiveLoop
from activelo_dist.pipeline.state import RunState, SelectionEntry, Step, load_state, run_name, save_state
from activelo_dist.pipeline.steps import flatten_eval

__all__ = ["ActiveLoop", "LoopDriver", "RunState", "SelectionEntry", "Step", "check_budget", "ensure_pool",
           "flatten_eval", "load_state", "prepare_catalog", "run_active_loop", "run_baselines", "run_name",
           "save_state"]
