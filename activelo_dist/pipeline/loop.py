"""Algorithm 1 of the paper (ActiveLO-training) for one strategy and seed.

    S_selected ← S_init                       ITSS (Eq. 10), random from itss.domain, or the full pool
    for r = 0, 1, …:
        M ← train(M, S_selected)              E_init epochs in round 0, E_round after (one model throughout)
        evaluate M on the test split          at the configured budgets, round 0 and the last round
        stop after the last round, when the pool is used up or the budget cap is reached
        scores ← AIS(M, S_total − S_selected) SRL + PIL, Eq. 11-17 (or the strategy's own ranking)
        S_selected ← S_selected ∪ top-h(scores)

What each step does and records (run state, reuse across runs, costs, MLflow, progress) is in
``pipeline/steps.py``. A step the run state already holds is skipped, so a job killed at any
point and started again with the same config resumes after the last completed step.
"""

from __future__ import annotations

import logging

from activelo_dist.pipeline.state import Step
from activelo_dist.pipeline.steps import RunSteps

logger = logging.getLogger(__name__)


class ActiveLoop(RunSteps):
    """Algorithm 1 for one strategy and seed. Plain object; ``job.LoopDriver`` runs it in a Ray actor."""

    def run(self) -> dict:
        st, tracker = self.state, self._tracker()
        tracker.start(self.strategy.name, self.seed)
        if st.finished:
            logger.info("[%s] already finished; nothing to do", st.run_name)
            return self.summary()
        self.once(Step.INIT.at(), self.initial_selection)  # S_init
        r = 0
        while True:
            self.once(Step.TRAIN.at(r), self.train, r)
            last = self.is_last_round(r)
            if self.has_test and (r in self.eval_rounds() or last):
                self.once(Step.EVAL.at(r), self.evaluate, r)
            if last:
                break
            if self.strategy.needs_scores:
                self.once(Step.SCORE.at(r), self.score, r)  # the remaining pool
            self.once(Step.SELECT.at(r), self.select, r)  # top h join S_selected in round r + 1
            r += 1
        st.finished = True
        self._save()
        tracker.finish(self.run_dir, st.checkpoint)
        return self.summary()

    def once(self, step: str, do, *args) -> None:
        """Run a step unless the run state has it done already (a resumed job)."""
        if not self.state.done(step):
            do(*args)
