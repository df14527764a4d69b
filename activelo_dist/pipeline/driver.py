"""The active-training loop (paper Algorithm 1) and the driver actor that runs it.

Per strategy × seed the driver keeps the pool state (catalog, selected with the round and reason
each joined, remaining), runs ITSS for S_init, then per round: train (Ray Train, continuing the
same model: E_init epochs first, E_round per round after), evaluate on the test groups, score the
remaining pool (Ray Data actor pool), add the top h, until the rounds or the budget run out.

The seed of a run changes everything that is random in it: the training order and augmentations
(``train.seed + seed``), the AIS augmentations, and random's picks; ITSS stays deterministic. Runs
that would compute the very same thing (activelo, srl and pil share their round-0 model for a
seed) reuse one another's training, evaluation and scores (``strategy.share_training``).

State is written atomically after every step (``state.json`` in the run folder); a job killed at
any point and started again with the same config resumes after the last completed step.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.config import Config, config_to_dict, write_config
from activelo_dist.core.ais import cost_full, cost_remain, cost_train
from activelo_dist.data.catalog import Catalog, read_catalog
from activelo_dist.data.outputs import temp_path
from activelo_dist.errors import ConfigError, StorageError
from activelo_dist.pipeline import protocol
from activelo_dist.pipeline.progress import PROGRESS_FILE, ProgressWriter
from activelo_dist.pipeline.strategies import get_strategy

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# persisted run state
# ---------------------------------------------------------------------------------------------
class Step(str, Enum):
    """The steps of a run; ``Step.TRAIN.at(2)`` is the key ``"train:2"`` kept in ``state.json``."""

    INIT = "init"
    TRAIN = "train"
    EVAL = "eval"
    SCORE = "score"
    SELECT = "select"

    def at(self, r: int | None = None) -> str:
        if self is Step.INIT:
            return self.value
        if r is None:
            raise ValueError(f"step {self.value} needs a round")
        return f"{self.value}:{int(r)}"


@dataclass
class SelectionEntry:
    """One selected sequence: the round it joined, why, and its score then (None: not scored)."""

    sequence_id: str
    round: int
    reason: str
    score: float | None = None

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> SelectionEntry:
        return cls(str(d["sequence_id"]), int(d["round"]), str(d["reason"]),
                   None if d.get("score") is None else float(d["score"]))


@dataclass
class RunState:
    strategy: str
    seed: int
    run_name: str
    mlflow_run_id: str | None = None
    selected: list[SelectionEntry] = field(default_factory=list)
    steps_done: list[str] = field(default_factory=list)
    checkpoint: str | None = None
    global_epoch: int = 0
    costs: dict = field(default_factory=lambda: {"sequence_epochs": 0, "sequence_passes_scored": 0,
                                                   "pairs_trained": 0, "pairs_scored": 0})
    rounds: list[dict] = field(default_factory=list)  # per round: metrics, wall times, budget
    finished: bool = False

    def done(self, step: str) -> bool:
        return step in self.steps_done

    def selected_ids(self) -> list[str]:
        return [s.sequence_id for s in self.selected]

    def selected_json(self, entries: list[SelectionEntry] | None = None) -> list[dict]:
        return [e.to_json() for e in (self.selected if entries is None else entries)]

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> RunState:
        d = dict(d)
        d["selected"] = [SelectionEntry.from_json(e) for e in d.get("selected", [])]
        return cls(**d)

    def round_record(self, r: int) -> dict:
        while len(self.rounds) <= r:
            self.rounds.append({"round": len(self.rounds), "wall_s": {}, "metrics": {}})
        return self.rounds[r]


def save_state(state: RunState, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    tmp.write_text(json.dumps(state.to_json(), indent=1, default=float))
    os.replace(tmp, path)


def load_state(path: Path) -> RunState | None:
    if not path.is_file():
        return None
    return RunState.from_json(json.loads(path.read_text()))


# ---------------------------------------------------------------------------------------------
# the loop for one strategy × seed
# ---------------------------------------------------------------------------------------------
class ActiveLoop:
    """Algorithm 1 for one strategy and seed. Plain object; ``LoopDriver`` runs it as a Ray actor."""

    def __init__(self, cfg: Config, catalog_path: Path, strategy: str, seed: int, run_dir: Path,
                 progress: ProgressWriter | None = None):
        self.cfg = cfg
        self.progress = progress
        self.catalog_path = Path(catalog_path)
        self.strategy = get_strategy(strategy, cfg.ais)
        self.seed = int(seed)
        self.run_dir = Path(run_dir)
        self.state_path = self.run_dir / "state.json"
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
        # and the lr drop sits where the protocol puts it (protocol.lr_drop_epoch: after the initial epochs)
        self.train_cfg = cfg.model_copy(update={"train": cfg.train.model_copy(
            update={"seed": cfg.train.seed + self.seed, "lr_drop_epoch": protocol.lr_drop_epoch(cfg)})})

    # -- helpers -------------------------------------------------------------------------------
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

    @property
    def n_rounds(self) -> int:
        return 0 if (self.strategy.selects_all or self.strategy.init_only) else self.cfg.strategy.rounds

    def eval_rounds(self) -> set[int]:
        """The rounds evaluated: every configured budget's, round 0 and the last (protocol.eval_rounds)."""
        return protocol.eval_rounds(self.cfg, self.n_pool, self.n_rounds)

    def planned_steps(self) -> int:
        """Steps of a full run (init, train/eval per round, score/select between rounds), for the ETA."""
        n = self.n_rounds
        evals = len(self.eval_rounds()) if self.has_test else 0
        between = n * (2 if self.strategy.needs_scores else 1)
        return 1 + (n + 1) + evals + between

    def _rng(self, purpose: str, r: int) -> np.random.Generator:
        h = int.from_bytes(hashlib.sha256(f"{self.strategy.name}/{purpose}".encode()).digest()[:4], "little")
        return np.random.default_rng(np.random.SeedSequence([self.seed, r, h]))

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

    def _budget_cap(self) -> int:
        return int(np.floor(self.cfg.strategy.max_budget_fraction * self.n_pool + 1e-9))

    def _tracker(self):
        from activelo_dist.pipeline.tracking import Tracker

        return Tracker(self.cfg, self.state, self._save)

    # -- steps ---------------------------------------------------------------------------------
    def initial_selection(self) -> None:
        cfg, st = self.cfg, self.state
        if self.strategy.selects_all:
            chosen, reason = self.pool_ids.to_pylist(), "full pool"
            scores: list[float | None] = [None] * len(chosen)
        elif not self.strategy.init_from_itss:  # seeded, from itss.domain only (the paper's 9 % set)
            chosen = protocol.draw_from_domain(Catalog.read(self.catalog_path), cfg.itss.domain, cfg.itss.u,
                                               self._rng("init", 0))
            reason = f"random init ({cfg.itss.domain})"
            scores = [None] * len(chosen)
        else:
            from activelo_dist.pipeline.itss import run_itss

            self._phase(0, "itss", f"select u={cfg.itss.u} of {self.n_pool}")
            out = self.cfg.root_path() / "itss" / "selection.json"
            sel = run_itss(cfg, self.catalog_path, cfg.itss.u, out)
            chosen, reason = list(sel.selected), "itss"
            scores = [sel.scores.get(s) for s in chosen]
        st.selected = [SelectionEntry(s, 0, reason, sc) for s, sc in zip(chosen, scores, strict=True)]
        self._tracker().log_selection(0, st.selected_json())
        self._mark(Step.INIT.at())

    def train(self, r: int) -> None:
        from activelo_dist.pipeline.train import TrainResult, train_model

        cfg, st = self.cfg, self.state
        epochs = self.epochs(r)
        ids = st.selected_ids()
        key = self._training_key(r)
        shared = cfg.root_path() / "shared_training" / f"{key}.json"
        t0 = time.perf_counter()
        if cfg.strategy.share_training and shared.is_file():
            res = TrainResult.from_json(json.loads(shared.read_text()), shared)
            logger.info("[%s] round %d: reusing training %s (same selection and schedule)", st.run_name, r, key)
            reused = True
        else:
            self._phase(r, "train", f"{len(ids)} sequences")
            if self.progress is not None:  # the console reads Ray Train's epoch reports there
                self.progress.update(train_dir=str(cfg.root_path() / "ray_results" / f"train-{key}"),
                                     epoch_from=st.global_epoch, epoch_to=st.global_epoch + epochs)
            res = train_model(self.train_cfg, self.catalog_path, ids, epochs, st.checkpoint,
                              run_name=f"train-{key}", mlflow_run_id=st.mlflow_run_id)
            if cfg.strategy.share_training:
                shared.parent.mkdir(parents=True, exist_ok=True)
                tmp = temp_path(shared)
                tmp.write_text(json.dumps(res.to_json(), default=float))
                os.replace(tmp, shared)
            reused = False
        wall = time.perf_counter() - t0
        st.checkpoint = res.checkpoint
        st.global_epoch = res.global_epoch
        st.costs["sequence_epochs"] += len(ids) * epochs
        st.costs["pairs_trained"] += res.pairs * epochs
        rec = st.round_record(r)
        rec.update(n_selected=len(ids), budget_pct=self.budget_pct(), epochs=epochs,
                   train_loss=res.loss, training_reused=reused,
                   training_key=key, lr=[h.get("lr") for h in res.history])
        rec["wall_s"]["train"] = wall
        self._tracker().log_round(r, {"train_loss": rec["train_loss"], "budget_pct": rec["budget_pct"],
                                      "n_selected": len(ids), "wall_train_s": wall, **self._cost_metrics(r)})
        self._mark(Step.TRAIN.at(r))

    def epochs(self, r: int) -> int:
        """The schedule: epochs trained in round r (the full pool's run has only round 0)."""
        sc = self.cfg.strategy
        if self.strategy.selects_all:
            return sc.epochs_full
        return sc.epochs_init if r == 0 else sc.epochs_round

    def _training_key(self, r: int) -> str:
        """Identifies a training result: the selection history and schedule up to round r."""
        st, d = self.state, config_to_dict(self.cfg)
        history = [sorted(s.sequence_id for s in st.selected if s.round <= k) for k in range(r + 1)]
        sched = [self.epochs(k) for k in range(r + 1)]
        blob = json.dumps({"h": history, "e": sched, "seed": self.train_cfg.train.seed, "full": self.strategy.selects_all,
                           "model": d["model"], "train": d["train"], "pre": d["preprocessing"],
                           "cat": str(self.catalog_path)}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _trained_checkpoint(self, r: int, phase: str) -> str:
        """The run state's checkpoint; evaluation and scoring come after a training round."""
        if self.state.checkpoint is None:
            raise StorageError(f"{self.state_path}: round {r} {phase}: the run state has no trained checkpoint")
        return self.state.checkpoint

    def evaluate(self, r: int) -> None:
        from activelo_dist.pipeline.evaluate import evaluate_checkpoint

        st = self.state
        self._phase(r, "evaluate", f"split {self.cfg.evaluation.split}")
        t0 = time.perf_counter()
        out_dir = self.run_dir / f"eval_round{r:02d}"
        key = st.round_record(r).get("training_key")
        shared = None
        if self.cfg.strategy.share_training and key:
            shared = self.cfg.root_path() / "shared_training" / f"eval-{key}-{evaluation_key(self.cfg, self.catalog_path)}"
        if shared is not None and (shared / "done.json").is_file():
            logger.info("[%s] round %d: reusing the evaluation of training %s", st.run_name, r, key)
            res = json.loads((shared / "done.json").read_text())
            out_dir = shared
        else:
            res = evaluate_checkpoint(self.cfg, self._trained_checkpoint(r, "evaluate"), self.catalog_path,
                                      split=self.cfg.evaluation.split, out_dir=out_dir)
            if shared is not None:
                _publish_dir(out_dir, shared, res)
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
        shared = self._shared_scores_path(r, remaining)
        if shared is not None and shared.is_file():
            import shutil

            import pyarrow.parquet as pq

            logger.info("[%s] round %d: reusing scores %s (same model, seed and remaining pool)", st.run_name, r,
                        shared.name)
            table = pq.read_table(shared)
            path.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shared, path)
        elif self.strategy.needs_ground_truth:  # the oracle: true pose error, never AIS
            from activelo_dist.pipeline.oracle import oracle_scores

            table = oracle_scores(self.cfg, self._trained_checkpoint(r, "score"), read_catalog(self.catalog_path),
                                  remaining, r)
            path = write_scores(table, path)
            if shared is not None:
                write_scores(table, shared)
        else:
            table = score_sequences(self.cfg, self._trained_checkpoint(r, "score"), read_catalog(self.catalog_path),
                                    remaining, r, seed=self.seed)
            path = write_scores(table, path)
            if shared is not None:
                write_scores(table, shared)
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

    def _shared_scores_path(self, r: int, remaining: pa.Array) -> Path | None:
        """Where scores of this model, seed and remaining pool are shared (None: not shared)."""
        key = self.state.round_record(r).get("training_key")
        if not (self.cfg.strategy.share_training and key):
            return None
        h = hashlib.sha256()
        h.update(json.dumps({"k": key, "seed": self.seed, "r": r, "ais": config_to_dict(self.cfg)["ais"],
                             "oracle": self.strategy.needs_ground_truth}, sort_keys=True).encode())
        ids = remaining.take(pc.sort_indices(remaining)).cast(pa.large_string())  # order-free digest, columnar
        for buf in ids.buffers()[1:]:
            h.update(memoryview(buf))
        return self.cfg.root_path() / "shared_training" / f"scores-{h.hexdigest()[:16]}.parquet"

    def select(self, r: int) -> None:
        st, cfg = self.state, self.cfg
        remaining = self.remaining()
        h = min(cfg.ais.h, len(remaining), self._budget_cap() - len(st.selected))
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
            cols = {"sequence_id": ids}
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

    def _cost_metrics(self, r: int) -> dict:
        st, cfg = self.state, self.cfg
        n_init = sum(1 for s in st.selected if s.round == 0)
        return {
            "cost_sequence_epochs": st.costs["sequence_epochs"],
            "cost_sequence_passes_scored": st.costs["sequence_passes_scored"],
            "paper_L_full": cost_full(self.n_pool, cfg.strategy.epochs_full),
            "paper_L_train": cost_train(n_init, cfg.ais.h, max(r - 1, 0), cfg.strategy.epochs_init,
                                        cfg.strategy.epochs_round) if r > 0 else n_init * cfg.strategy.epochs_init,
            "paper_L_remain": cost_remain(self.n_pool, n_init, cfg.ais.h, max(r - 1, 0)) if r > 0 else 0,
        }

    # -- the loop ------------------------------------------------------------------------------
    def run(self) -> dict:
        cfg, st = self.cfg, self.state
        tracker = self._tracker()
        tracker.start(self.strategy.name, self.seed)
        if st.finished:
            logger.info("[%s] already finished; nothing to do", st.run_name)
            return self.summary()
        if not st.done(Step.INIT.at()):
            write_config(cfg, self.run_dir / "config.yaml")
            tracker.log_artifact(self.run_dir / "config.yaml", "")
            self.initial_selection()
        last_round = self.n_rounds
        r = 0
        while True:
            if not st.done(Step.TRAIN.at(r)):
                self.train(r)
            is_last = (r >= last_round or not self.remaining_mask().any()
                       or len(st.selected) >= self._budget_cap())
            if self.has_test and (r in self.eval_rounds() or is_last) and not st.done(Step.EVAL.at(r)):
                self.evaluate(r)
            if is_last:
                break
            if self.strategy.needs_scores and not st.done(Step.SCORE.at(r)):
                self.score(r)
            if not st.done(Step.SELECT.at(r)):
                self.select(r)
            r += 1
        st.finished = True
        self._save()
        tracker.finish(self.run_dir, st.checkpoint)
        return self.summary()

    def summary(self) -> dict:
        st = self.state
        return {
            "strategy": st.strategy, "seed": st.seed, "run_dir": str(self.run_dir),
            "mlflow_run_id": st.mlflow_run_id, "selected": st.selected_ids(),
            "budget_pct": self.budget_pct(), "checkpoint": st.checkpoint, "costs": st.costs,
            "rounds": [{k: v for k, v in rec.items() if k != "scores_path"} for rec in st.rounds],
        }


def evaluation_key(cfg: Config, catalog_path: Path) -> str:
    """Identifies an evaluation's inputs beside the predictor: the catalog and the evaluation settings."""
    tree = config_to_dict(cfg)  # the baseline settings too (they were part of the evaluation section)
    blob = json.dumps({"ev": tree["evaluation"], "bl": tree["baselines"], "cat": str(catalog_path)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:10]


def _publish_dir(src: Path, dst: Path, res: dict) -> None:
    """Copy an evaluation folder to its shared place, ``done.json`` (the result) last."""
    import shutil

    tmp = dst.with_name(dst.name + f".{os.getpid()}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    if src.is_dir():
        shutil.copytree(src, tmp)
    else:
        tmp.mkdir(parents=True)
    (tmp / "done.json").write_text(json.dumps(res, default=float))
    if dst.exists():
        shutil.rmtree(dst)
    os.replace(tmp, dst)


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


# ---------------------------------------------------------------------------------------------
# whole job: pool, every strategy × seed
# ---------------------------------------------------------------------------------------------
def ensure_pool(cfg: Config) -> Path:
    """The catalog path; generates the configured synthetic pool first when it is absent."""
    from activelo_dist.data.catalog import catalog_exists

    path = cfg.catalog_path()
    if catalog_exists(path):  # one parquet file or a folder of shards
        if cfg.data.synth_preset:  # a pool generated from an older preset version is refused, not reused
            from activelo_dist.pipeline.synth_job import check_pool_current

            check_pool_current(path, cfg.data.synth_preset)
        return path
    if not cfg.data.synth_preset:
        raise ConfigError(f"{path}: catalog not found and data.synth_preset is empty (nothing to generate)")
    from activelo_dist.pipeline.synth_job import generate_pool

    logger.info("catalog %s absent: generating the '%s' synthetic pool", path, cfg.data.synth_preset)
    return Path(generate_pool(cfg.data.synth_preset, path.parent, cfg.data.synth_seed, cfg.ray.num_cpus,
                              cfg.data.kitti_poses, progress=True, ray_cfg=cfg.ray))


def prepare_catalog(cfg: Config, catalog_path: Path) -> Path:
    """Quarantine bad sequences (or fail at once with data.strict); returns the catalog to use."""
    from activelo_dist.data.catalog import write_catalog
    from activelo_dist.data.validate import write_quarantine_report
    from activelo_dist.pipeline.validate_job import quarantine_pool

    table = read_catalog(catalog_path)
    # large pools are checked on Ray Data workers, not one sequence after another on the driver
    good, report = quarantine_pool(table, strict=cfg.data.strict, point_columns=cfg.data.point_columns)
    out_dir = cfg.root_path() / "quarantine"
    write_quarantine_report(report, out_dir / "report.json")
    if not report:
        return catalog_path
    logger.warning("%d sequence(s) quarantined (see %s): %s", len(report), out_dir / "report.json",
                   ", ".join(f"{r['sequence_id']} ({r['reasons'][0]})" for r in report[:5]))
    return write_catalog(good, out_dir / "catalog.parquet")


def check_budget(cfg: Config, catalog_path: Path) -> None:
    """Impossible budgets fail before any work starts, naming the key to change."""
    catalog = Catalog.read(catalog_path)
    n_pool, n_dom = catalog.count("pool"), catalog.count("pool", cfg.itss.domain)
    if cfg.itss.u > n_pool:
        raise ConfigError(f"itss.u = {cfg.itss.u} is larger than the pool ({n_pool} sequences in {catalog_path})")
    uses_domain = any(not get_strategy(n).selects_all for n in cfg.strategy.names)  # ITSS and random_init
    if uses_domain and cfg.itss.u > n_dom:
        raise ConfigError(f"itss.u = {cfg.itss.u} but the pool has only {n_dom} sequences of domain "
                          f"'{cfg.itss.domain}' (itss.domain) to choose the initial set from")
    protocol.check_protocol(cfg, n_pool)


def run_baselines(cfg: Config, catalog_path: Path, progress: ProgressWriter | None = None) -> list[dict]:
    """The classical rows of Table I: every ``baselines.methods`` method on the test split, once.

    Results are kept under ``<storage.root>/baselines/`` keyed by the catalog, the evaluation
    and the baseline settings, so a resumed or repeated job reuses them; each is logged as one MLflow run."""
    from activelo_dist.pipeline.evaluate import evaluate_baseline, write_result
    from activelo_dist.pipeline.tracking import log_baseline

    out = []
    key = evaluation_key(cfg, catalog_path)
    for method in cfg.baselines.methods:  # names checked by run_active_loop before any work
        path = cfg.root_path() / "baselines" / f"{method}-{key}.json"
        if path.is_file():
            res = json.loads(path.read_text())
        else:
            if progress is not None:
                progress.update(run=f"baseline-{method}", phase="evaluate", detail=f"classical baseline {method}",
                                round=0, n_rounds=0)
            t0 = time.perf_counter()
            res = evaluate_baseline(cfg, method, catalog_path, split=cfg.evaluation.split,
                                    out_dir=path.with_suffix(""))
            res["wall_s"] = time.perf_counter() - t0
            write_result(res, path, "activelo run (baselines)")
            logger.info("baseline %s: %.0f s, avg t_rel %s", method, res["wall_s"], (res.get("avg") or {}).get("t_rel"))
        metrics = flatten_eval(res)
        log_baseline(cfg, method, metrics, path)
        out.append({"method": method, "result": str(path), "metrics": metrics})
    return out


def run_name(strategy: str, seed: int) -> str:
    return f"{strategy}-s{seed}"


class LoopDriver:
    """The driver actor: holds the pool state of every strategy × seed and runs them in turn."""

    def __init__(self, cfg_dict: dict):
        from activelo_dist.config import Config as _Config
        from activelo_dist.redact import RedactingFormatter

        handler = logging.StreamHandler()  # this actor's lines reach run.log / the driver: credentials masked
        handler.setFormatter(RedactingFormatter("%(levelname)s %(name)s: %(message)s"))
        logging.basicConfig(level=logging.INFO, handlers=[handler])
        self.cfg = _Config.model_validate(cfg_dict)

    def run(self) -> dict:
        cfg = self.cfg
        exp_dir = cfg.experiment_dir()
        progress = ProgressWriter(exp_dir / PROGRESS_FILE)
        progress.update(phase="pool", detail="generate or check the pool", run="", n_runs=0)
        catalog = prepare_catalog(cfg, ensure_pool(cfg))
        check_budget(cfg, catalog)
        # every strategy over every seed; seed-major, so a stopped benchmark has whole seeds
        plan = [(name, seed) for seed in cfg.strategy.seeds for name in cfg.strategy.names]
        loops = [ActiveLoop(cfg, catalog, name, seed, exp_dir / run_name(name, seed), progress)
                 for name, seed in plan]
        progress.update(n_runs=len(loops), steps_total=sum(lp.planned_steps() for lp in loops),
                        steps_done=sum(len(lp.state.steps_done) for lp in loops))
        baselines = run_baselines(cfg, catalog, progress) if loops and loops[0].has_test else []
        results = []
        for i, loop in enumerate(loops):
            progress.update(run_index=i + 1, run=loop.state.run_name)
            results.append(loop.run())
        summary = {"experiment": cfg.tracking.experiment, "catalog": str(catalog), "runs": results,
                   "baselines": baselines}
        out = exp_dir / "summary.json"
        out.write_text(json.dumps(summary, indent=1, default=float))
        summary["summary_path"] = str(out)
        progress.update(phase="done", detail="", steps_done=progress.state.get("steps_total", 0))
        return summary


def run_active_loop(cfg: Config, on_wait=None) -> dict:
    """Entry point of `activelo run` and jobs/active_loop.py: the whole job on (local) Ray.

    ``on_wait()`` is called about twice a second while the driver actor works (the console's
    progress display reads ``<experiment dir>/progress.json`` then)."""
    import ray

    from activelo_dist.data.baselines import check_method
    from activelo_dist.pipeline.preflight import preflight
    from activelo_dist.pipeline.ray_utils import init_ray

    for name in cfg.strategy.names:
        get_strategy(name)  # unknown names fail before any work
    for method in cfg.baselines.methods:
        check_method(method)
    if "://" in cfg.storage.root:
        raise ConfigError(
            f"storage.root {cfg.storage.root!r}: the active loop keeps its pool, run state and checkpoints on a "
            "filesystem path; on a cluster mount the shared store on every node (NFS, a PVC, s3fs/gcsfuse) and "
            "set storage.root to that path (see docs/cluster.md)"
        )
    preflight(cfg)
    from activelo_dist.pipeline.lock import hold_root, release_root

    hold_root(cfg.root_path(), "activelo run")  # one writer per storage root, before any work
    try:
        init_ray(cfg.ray)
        cfg.root_path().mkdir(parents=True, exist_ok=True)
        actor_cls = ray.remote(num_cpus=0, max_restarts=0)(LoopDriver)
        driver = actor_cls.options(name=None).remote(config_to_dict(cfg))
        ref = driver.run.remote()  # type: ignore[attr-defined]  # ray's stubs type the ActorClass as LoopDriver
        while on_wait is not None and not ray.wait([ref], timeout=0.5)[0]:
            on_wait()
        return ray.get(ref)
    finally:
        release_root(cfg.root_path())


def catalog_table(path: Path) -> pa.Table:
    return read_catalog(path)
