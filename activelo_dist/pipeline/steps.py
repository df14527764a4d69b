"""The steps of Algorithm 1 for one run, with their bookkeeping (``pipeline/loop.py`` is the algorithm).

Each step does its work, or takes it from the reuse store (``pipeline/reuse.py``), then records
what it did in the run state (``pipeline/state.py``: costs, wall times, metrics), logs it to
MLflow (``pipeline/tracking.py``), updates the progress file and marks itself done.

The seed of a run changes everything that is random in it: the training order and augmentations
(``train.seed + seed``), the AIS augmentations, and random's picks; ITSS stays deterministic.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.config import Config, config_to_dict, write_config
from activelo_dist.data.catalog import Catalog, read_catalog
from activelo_dist.errors import ConfigError, StorageError
from activelo_dist.pipeline import protocol
from activelo_dist.pipeline.initial_sets import initial_set
from activelo_dist.pipeline.progress import ProgressWriter
from activelo_dist.pipeline.reuse import Hit, ReuseStore, evaluation_key, reuse_line, scores_key, training_key
from activelo_dist.pipeline.state import RunState, SelectionEntry, Step, cost_metrics, load_state, save_state
from activelo_dist.pipeline.strategies import get_strategy

logger = logging.getLogger(__name__)


def flatten_eval(res: dict) -> dict:
    """Evaluation JSON → flat MLflow metrics: t_rel/r_rel/rpe per group and their average."""
    out: dict[str, float] = {}
    for g, vals in (res.get("groups") or {}).items():
        for k in ("t_rel", "r_rel", "rpe_t", "rpe_r"):
            v = vals.get(k)
            if v is not None and np.isfinite(v):
                out[f"{g}/{k}"] = float(v)
    for k in ("t_rel", "r_rel", "rpe_t", "rpe_r"):
        v = (res.get("avg") or {}).get(k)
        if v is not None and np.isfinite(v):
            out[f"avg/{k}"] = float(v)
    return out


class RunSteps:
    """One strategy × seed: its state, and the steps ``ActiveLoop.run`` calls in the paper's order."""

    def __init__(self, cfg: Config, catalog_path: Path, strategy: str, seed: int, run_dir: Path,
                 progress: ProgressWriter | None = None):
        self.cfg = cfg
        self.progress = progress
        self.catalog_path = Path(catalog_path)
        self.strategy = get_strategy(strategy, cfg.ais)
        self.seed = int(seed)
        self.run_dir = Path(run_dir)
        self.state_path = self.run_dir / "state.json"
        self.store = ReuseStore(cfg.root_path(), cfg.strategy.share_training)
        catalog = Catalog.read(self.catalog_path)
        # columnar: no Python string per pool sequence is kept on the driver
        self.pool_ids = catalog.pool_ids()
        self.n_pool = len(self.pool_ids)
        self.has_test = catalog.has_split(cfg.evaluation.split)
        if self.n_pool == 0:
            raise ConfigError(f"{self.catalog_path}: no sequence with split 'pool' to select from")
        self.state = load_state(self.state_path) or RunState(strategy, self.seed, self.run_dir.name)
        if self.state.strategy != strategy or self.state.seed != self.seed:
            raise ConfigError(f"{self.state_path}: belongs to {self.state.strategy}/seed {self.state.seed}")
        # the run's seed moves the training order and augmentations (seed 0 = train.seed itself)
        # and the lr drop sits where the protocol puts it (protocol.lr_drop_epoch: after the initial
        # epochs, or, settling each round, per training call: _round_train_cfg)
        drop = {} if cfg.strategy.lr_settle_epochs else {"lr_drop_epoch": protocol.lr_drop_epoch(cfg)}
        self.train_cfg = cfg.model_copy(update={"train": cfg.train.model_copy(
            update={"seed": cfg.train.seed + self.seed, **drop})})

    # -- bookkeeping ---------------------------------------------------------------------------
    def _save(self) -> None:
        save_state(self.state, self.state_path)

    def _mark(self, step: str) -> None:
        self.state.steps_done.append(step)
        self._save()
        logger.info("[%s] step %s done", self.state.run_name, step)
        if self.progress is not None:
            self.progress.step_done()

    def _phase(self, r: int, phase: str, detail: str = "", **extra) -> None:
        if self.progress is not None:
            self.progress.update(run=self.state.run_name, round=r, n_rounds=self.n_rounds, phase=phase,
                                 detail=detail, train_dir=None, **extra)

    def _reused(self, r: int, step: str, what: list[str], hit: Hit) -> None:
        """Say once (log, progress line, round record) what this step took from the store and whose it was."""
        line = reuse_line(r, what, hit, self.strategy.name)
        logger.info("[%s] %s", self.state.run_name, line)
        self.state.round_record(r).setdefault("reused", {})[step] = hit.producer or str(hit.path)
        self._phase(r, step, line.partition(": ")[2], reused=f"{self.state.run_name} {line}")

    def _tracker(self):
        from activelo_dist.pipeline.tracking import Tracker

        return Tracker(self.cfg, self.state, self._save)

    def _rng(self, purpose: str, r: int) -> np.random.Generator:
        h = int.from_bytes(hashlib.sha256(f"{self.strategy.name}/{purpose}".encode()).digest()[:4], "little")
        return np.random.default_rng(np.random.SeedSequence([self.seed, r, h]))

    def _cost_metrics(self, r: int) -> dict:
        sc = self.cfg.strategy
        return cost_metrics(self.state, self.n_pool, self.cfg.ais.h, sc.epochs_full, sc.epochs_init,
                            sc.epochs_round, r)

    def _producer(self, r: int) -> tuple[str, str, int]:
        return self.state.run_name, self.strategy.name, r

    # -- the run's shape -----------------------------------------------------------------------
    @property
    def n_rounds(self) -> int:
        return 0 if (self.strategy.selects_all or self.strategy.init_only) else self.cfg.strategy.rounds

    def eval_rounds(self) -> set[int]:
        """The rounds evaluated: every configured budget's, round 0 and the last (protocol.eval_rounds)."""
        return protocol.eval_rounds(self.cfg, self.n_pool, self.n_rounds)

    def is_last_round(self, r: int) -> bool:
        """No selection after round r: the rounds or the pool are used up."""
        return r >= self.n_rounds or not self.remaining_mask().any() or len(self.state.selected) >= self.n_pool

    def planned_steps(self) -> int:
        """Steps of a full run (init, train/eval per round, score/select between rounds), for the ETA."""
        n = self.n_rounds
        evals = len(self.eval_rounds()) if self.has_test else 0
        between = n * (2 if self.strategy.needs_scores else 1)
        return 1 + (n + 1) + evals + between

    def epochs(self, r: int) -> int:
        """The schedule: epochs trained in round r (the full pool's run has only round 0)."""
        sc = self.cfg.strategy
        if self.strategy.selects_all:
            return sc.epochs_full
        return sc.epochs_init if r == 0 else sc.epochs_round

    def remaining_mask(self) -> np.ndarray:
        """``[n_pool] bool``: pool sequences not selected yet (one arrow is_in, no per-id Python)."""
        chosen = pa.array(self.state.selected_ids(), pa.string())
        return ~pc.is_in(self.pool_ids, value_set=chosen).to_numpy(zero_copy_only=False)

    def remaining(self) -> pa.Array:
        """Ids of the pool sequences not selected yet, in pool order (an arrow array)."""
        return self.pool_ids.filter(pa.array(self.remaining_mask()))

    def remaining_ids(self) -> list[str]:
        return self.remaining().to_pylist()

    def budget_pct(self) -> float:
        return 100.0 * len(self.state.selected) / self.n_pool

    def _round_train_cfg(self, start_epoch: int, epochs: int):
        """The training config of one call: with ``strategy.lr_settle_epochs`` its drop is the call's own."""
        if not self.cfg.strategy.lr_settle_epochs:
            return self.train_cfg
        drop = protocol.lr_drop_epoch(self.cfg, start_epoch, epochs)
        return self.train_cfg.model_copy(update={"train": self.train_cfg.train.model_copy(update={"lr_drop_epoch": drop})})

    def _training_key(self, r: int) -> str:
        """Identifies a training result: the selection history and schedule up to round r."""
        return training_key(self.state.history(r), [self.epochs(k) for k in range(r + 1)],
                            self.train_cfg.train.seed, self.strategy.selects_all, config_to_dict(self.cfg),
                            self.catalog_path)

    def _trained_checkpoint(self, r: int, phase: str) -> str:
        """The run state's checkpoint; evaluation and scoring come after a training round."""
        if self.state.checkpoint is None:
            raise StorageError(f"{self.state_path}: round {r} {phase}: the run state has no trained checkpoint")
        return self.state.checkpoint

    # -- the steps -----------------------------------------------------------------------------
    def initial_selection(self) -> None:
        cfg, st = self.cfg, self.state
        write_config(cfg, self.run_dir / "config.yaml")
        self._tracker().log_artifact(self.run_dir / "config.yaml", "")
        if self.strategy.init_from_itss and not self.strategy.selects_all:
            self._phase(0, "itss", f"select u={cfg.itss.u} of {self.n_pool}")
        st.selected = initial_set(cfg, self.strategy, self.catalog_path, self.pool_ids, lambda: self._rng("init", 0))
        self._tracker().log_selection(0, st.selected_json())
        self._mark(Step.INIT.at())

    def train(self, r: int) -> None:
        from activelo_dist.pipeline.train import TrainResult, train_model

        cfg, st = self.cfg, self.state
        epochs, ids, key = self.epochs(r), st.selected_ids(), self._training_key(r)
        t0 = time.perf_counter()
        hit = self.store.find("training", key)
        if hit is not None:
            import json

            res = TrainResult.from_json(json.loads(hit.path.read_text()), hit.path)
            self._reused(r, "train", ["training"], hit)
        else:
            self._phase(r, "train", f"{len(ids)} sequences")
            if self.progress is not None:  # the console reads Ray Train's epoch reports there
                self.progress.update(train_dir=str(cfg.root_path() / "ray_results" / f"train-{key}"),
                                     epoch_from=st.global_epoch, epoch_to=st.global_epoch + epochs)
            res = train_model(self._round_train_cfg(st.global_epoch, epochs), self.catalog_path, ids, epochs,
                              st.checkpoint,
                              run_name=f"train-{key}", mlflow_run_id=st.mlflow_run_id)
            self.store.put_json("training", key, res.to_json(), self._producer(r))
        wall = time.perf_counter() - t0
        st.checkpoint, st.global_epoch = res.checkpoint, res.global_epoch
        st.costs["sequence_epochs"] += len(ids) * epochs
        st.costs["pairs_trained"] += res.pairs * epochs
        rec = st.round_record(r)
        rec.update(n_selected=len(ids), budget_pct=self.budget_pct(), epochs=epochs, train_loss=res.loss,
                   training_reused=hit is not None, training_key=key, lr=[h.get("lr") for h in res.history])
        rec["wall_s"]["train"] = wall
        self._tracker().log_round(r, {"train_loss": rec["train_loss"], "budget_pct": rec["budget_pct"],
                                      "n_selected": len(ids), "wall_train_s": wall, **self._cost_metrics(r)})
        self._mark(Step.TRAIN.at(r))

    def evaluate(self, r: int) -> None:
        from activelo_dist.pipeline.evaluate import evaluate_checkpoint

        st = self.state
        self._phase(r, "evaluate", f"split {self.cfg.evaluation.split}")
        t0 = time.perf_counter()
        out_dir = self.run_dir / f"eval_round{r:02d}"
        tkey = st.round_record(r).get("training_key")
        key = f"{tkey}-{evaluation_key(config_to_dict(self.cfg), self.catalog_path)}" if tkey else None
        hit = self.store.find("evaluation", key)
        if hit is not None:
            import json

            res = json.loads((hit.path / "done.json").read_text())
            out_dir = hit.path
            self._reused(r, "evaluate", ["evaluation"], hit)
        else:
            res = evaluate_checkpoint(self.cfg, self._trained_checkpoint(r, "evaluate"), self.catalog_path,
                                      split=self.cfg.evaluation.split, out_dir=out_dir)
            if key:
                self.store.put_folder("evaluation", key, out_dir, res, self._producer(r))
        wall = time.perf_counter() - t0
        metrics = flatten_eval(res)
        rec = st.round_record(r)
        rec["metrics"] = metrics
        rec["wall_s"]["evaluate"] = wall
        # the per-sequence result the run folder keeps (activelo compare reads it; MLflow mirrors it)
        rec["eval_path"] = str(protocol.write_round_eval(self.run_dir, protocol.round_eval_record(
            res, self.strategy, self.seed, r, self.budget_pct(), len(st.selected),
            {"global_epoch": st.global_epoch, "training_key": rec.get("training_key"), "wall_s": wall})))
        tracker = self._tracker()
        tracker.log_round(r, {**metrics, "wall_evaluate_s": wall, "budget_pct": self.budget_pct()})
        tracker.log_artifacts(out_dir, f"round{r:02d}/eval")
        tracker.log_artifact(Path(rec["eval_path"]), f"round{r:02d}")
        self._mark(Step.EVAL.at(r))

    def score(self, r: int) -> None:
        from activelo_dist.pipeline.scoring import score_sequences, write_scores

        st = self.state
        remaining = self.remaining()
        self._phase(r, "score", f"{len(remaining)} sequences")
        t0 = time.perf_counter()
        path = self.run_dir / f"scores_round{r:02d}.parquet"
        tkey = st.round_record(r).get("training_key")
        gain = self.strategy.needs_val_gradient
        key = scores_key(tkey, self.seed, r, config_to_dict(self.cfg), self.strategy.needs_ground_truth,
                         remaining, gain) if tkey else None
        hit = self.store.find("scores", key)
        if hit is not None:
            import pyarrow.parquet as pq

            table = pq.read_table(hit.path)
            path.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(hit.path, path)
            self._reused(r, "score", ["scores"], hit)
        else:
            if self.strategy.needs_ground_truth:  # the oracle: true pose error, never AIS
                from activelo_dist.pipeline.oracle import oracle_scores

                table = oracle_scores(self.cfg, self._trained_checkpoint(r, "score"),
                                      read_catalog(self.catalog_path), remaining, r, gain=gain)
            else:
                table = score_sequences(self.cfg, self._trained_checkpoint(r, "score"),
                                        read_catalog(self.catalog_path), remaining, r, seed=self.seed)
            path = write_scores(table, path)
            if key:
                self.store.put_file("scores", key, lambda p: write_scores(table, p), self._producer(r))
        wall = time.perf_counter() - t0
        st.costs["sequence_passes_scored"] += len(remaining)
        st.costs["pairs_scored"] += int(pc.sum(table.column("n_pairs")).as_py() or 0)
        rec = st.round_record(r)
        rec["wall_s"]["score"] = wall
        rec["scores_path"] = str(path)
        tracker = self._tracker()
        tracker.log_round(r, {"wall_score_s": wall, **self._cost_metrics(r)})
        tracker.log_artifact(path, f"round{r:02d}")
        self._mark(Step.SCORE.at(r))

    def select(self, r: int) -> None:
        st, cfg = self.state, self.cfg
        remaining = self.remaining()
        h = min(cfg.ais.h, len(remaining))
        self._phase(r, "select", f"top {h} of {len(remaining)}")
        t0 = time.perf_counter()
        if self.strategy.needs_scores:
            import pyarrow.parquet as pq

            table = pq.read_table(st.round_record(r)["scores_path"])
            ids = table.column("sequence_id").combine_chunks()
            cols = {c: table.column(c).to_numpy(zero_copy_only=False) for c in table.column_names if c != "sequence_id"}
            cols["sequence_id"] = ids
        else:
            ids = remaining
            cols = {"sequence_id": ids, **self._catalog_columns(ids)}
        # columnar ranking: the pool's ids stay an arrow array; only the h chosen become Python
        top, scores_all = self.strategy.select_top(ids, cols, h, self._rng("select", r))
        if "srl" in cols and "pil" in cols and len(ids):  # both AIS terms at work? (per round, state + MLflow)
            from activelo_dist.pipeline.strategies import term_diagnostics

            terms = term_diagnostics(cols, cfg.ais.h, cfg.ais)
            st.round_record(r)["ais_terms"] = terms
            self._tracker().log_round(r, terms)
        chosen = ids.take(pa.array(top, pa.int64())).to_pylist()
        new = [SelectionEntry(s, r + 1, f"{self.strategy.name} top-{h} of {len(ids)}",
                              float(scores_all[i]) if np.isfinite(scores_all[i]) else None)
               for s, i in zip(chosen, top, strict=True)]
        st.selected.extend(new)
        st.round_record(r)["wall_s"]["select"] = time.perf_counter() - t0
        self._tracker().log_selection(r + 1, st.selected_json(new))
        self._mark(Step.SELECT.at(r))

    def _catalog_columns(self, ids: pa.Array) -> dict[str, np.ndarray]:
        """The catalog columns the strategy ranks by (``Strategy.catalog_columns``, required catalog
        columns), in ``ids``' order; a missing value (NaN: e.g. a drive imported without its weather)
        is a ConfigError naming the file."""
        want = self.strategy.catalog_columns
        if not want:
            return {}
        table = Catalog.read(self.catalog_path).pool().table
        idx = pc.index_in(ids, value_set=table.column("sequence_id").combine_chunks()).to_numpy(zero_copy_only=False)
        out = {}
        for c in want:
            col = table.column(c).to_numpy(zero_copy_only=False).astype(np.float64)[idx]
            if not np.isfinite(col).all():
                raise ConfigError(f"{self.catalog_path}: strategy {self.strategy.name!r}: column {c!r} has missing "
                                  "values for some remaining pool sequences")
            out[c] = col
        return out

    def summary(self) -> dict:
        st = self.state
        return {
            "strategy": st.strategy, "seed": st.seed, "run_dir": str(self.run_dir),
            "mlflow_run_id": st.mlflow_run_id, "selected": st.selected_ids(),
            "budget_pct": self.budget_pct(), "checkpoint": st.checkpoint, "costs": st.costs,
            "rounds": [{k: v for k, v in rec.items() if k != "scores_path"} for rec in st.rounds],
        }
