"""Training the odometry net on Ray Train (V2): ``TorchTrainer`` + DDP, one shard of pairs per worker.

Driver side, ``train_model`` (called by the active loop every round):

1. pair rows of the selected sequences (``model/pairs.py``) -> a Ray Dataset
2. scans not yet preprocessed are computed in parallel by Ray Data into the ``ScanCache``
3. ``TorchTrainer(train_loop_per_worker)`` with ``RunConfig(storage_path=<root>/ray_results, name=run_name)``:
   checkpoints every epoch, resumes from the latest one when the same ``name`` runs again (Ray Train
   V2 restores its checkpoint manager from storage), retries worker failures (``FailureConfig``)
4. returns the last checkpoint (a directory with ``model.pt``), the global epoch, loss and history.

Worker side, ``train_loop_per_worker(config)`` builds everything from the plain ``config`` dict:
model (from the resumed / initial checkpoint's model config when there is one), Adam with the paper's
betas and learning-rate schedule in *global* epochs (``lr`` before ``lr_drop_epoch``, ``lr_after``
from it on, counted across rounds), and trains ``target_epoch - global_epoch`` epochs. The worker
reads its Ray Data shard once per run (pair rows are tiny) and reshuffles it every epoch with a
generator seeded by (seed, global epoch, rank): re-executing the split costs ~0.5 s per epoch,
as much as a whole epoch of a small round. Rank 0 writes the
checkpoint and logs metrics to MLflow (``MlflowClient`` with the URI from the config, step = global
epoch); every rank calls ``ray.train.report``.
"""

from __future__ import annotations

import json
import logging
import math
import os
import resource
import tempfile
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from pydantic import ConfigDict

from activelo_dist.config import Config, PreprocessParams, Section, TrainConfig
from activelo_dist.data.outputs import temp_path
from activelo_dist.data.preprocess import ScanCache, preprocess_params
from activelo_dist.errors import ConfigError, DataError, StorageError
from activelo_dist.model.augment import augment_source, perturb
from activelo_dist.model.infer import CHECKPOINT_FILE, plain_metadata, read_checkpoint
from activelo_dist.model.loss import LossParams, loss_params, odometry_loss
from activelo_dist.model.net import NetParams, OdometryNet, model_params
from activelo_dist.model.pairs import PairLoader, forward_batch, training_pairs

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# shared by the Ray loop and the plain (single-process) loop
# ---------------------------------------------------------------------------------------------
def lr_for_epoch(global_epoch: int, lr: float, lr_after: float, lr_drop_epoch: int) -> float:
    """Paper schedule: ``lr`` for global epochs ``0 .. lr_drop_epoch-1``, then ``lr_after``."""
    return lr if global_epoch < lr_drop_epoch else lr_after


def make_optimizer(model: torch.nn.Module, lr: float, betas) -> torch.optim.Optimizer:
    try:
        return torch.optim.Adam(model.parameters(), lr=lr, betas=tuple(betas), fused=True)
    except (RuntimeError, TypeError):  # fused kernels unavailable for this device/dtype
        return torch.optim.Adam(model.parameters(), lr=lr, betas=tuple(betas))


def train_step(model, optimizer, batch: dict, lp: LossParams, aug: dict | None = None,
               rng: np.random.Generator | None = None) -> dict:
    """One optimizer step. ``aug`` (``TrainConfig`` keys ``aug_yaw_deg``, ``aug_translation_m``,
    ``init_perturb_prob``, ``init_perturb_m``, ``init_perturb_deg``) turns on the source augmentation and
    the perturbed starting poses of ``model/augment.py``; ``rng`` draws them."""
    T_init = None
    if aug and rng is not None:
        batch = augment_source(batch, rng, aug.get("aug_yaw_deg", 0.0), aug.get("aug_translation_m", 0.0))
        if rng.random() < aug.get("init_perturb_prob", 0.0):
            with torch.no_grad():
                T0 = forward_batch(model, batch)["T"]
            T_init = perturb(T0, rng, aug.get("init_perturb_m", 0.1), aug.get("init_perturb_deg", 0.5))
    out = forward_batch(model, batch, T_init)
    loss, stats = odometry_loss(out, batch["tgt_xyz"], lp, batch.get("T_gt"), batch.get("src_loss_xyz"),
                                batch.get("src_loss_planarity"))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    return stats


def _non_finite_error(exc: Exception) -> bool:
    """An error of a forward pass that met NaN/inf (kNN, solver) rather than a bug."""
    text = str(exc).lower()
    return isinstance(exc, (ValueError, RuntimeError, FloatingPointError)) and ("finite" in text or "nan" in text)


def _weights_finite(model) -> bool:
    with torch.no_grad():
        return all(bool(torch.isfinite(p).all()) for p in model.parameters())


def save_checkpoint(directory: str | Path, model, optimizer, net_params: NetParams, pre: dict, global_epoch: int, history: list) -> Path:
    module = model.module if hasattr(model, "module") else model
    path = Path(directory) / CHECKPOINT_FILE
    tmp = temp_path(path)
    torch.save(
        {
            "model_state": module.state_dict(),
            "model_config": net_params.model_dump(),
            "preprocess": pre,
            "optimizer_state": optimizer.state_dict(),
            "global_epoch": int(global_epoch),
            "history": plain_metadata(history),  # loads with weights_only=True
        },
        tmp,
    )
    os.replace(tmp, path)
    return path


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _mean_stats(stats: list[dict], weights: list[int]) -> dict:
    keys = set().union(*stats) if stats else set()
    out = {}
    for k in keys:
        vals = [(s[k], w) for s, w in zip(stats, weights, strict=True) if k in s]
        out[k] = float(sum(v * w for v, w in vals) / max(1, sum(w for _, w in vals)))
    return out


@dataclass(frozen=True)
class EpochStats:
    """One worker's epoch: its pair-weighted mean metrics, its pair count, its epoch time."""

    metrics: dict[str, float]
    pairs: int
    epoch_s: float


def combine_epoch_stats(per_worker: list[EpochStats]) -> EpochStats:
    """The workers' epochs as one: each metric weighted by the pairs of the workers that report
    it, the pairs summed, the epoch time averaged over workers."""
    if not per_worker:
        raise ValueError("combine_epoch_stats: no worker statistics")
    keys = sorted(set().union(*(w.metrics for w in per_worker)))
    metrics = {}
    for k in keys:
        have = [w for w in per_worker if k in w.metrics]
        metrics[k] = float(sum(w.metrics[k] * w.pairs for w in have) / max(1, sum(w.pairs for w in have)))
    return EpochStats(metrics, int(sum(w.pairs for w in per_worker)),
                      float(sum(w.epoch_s for w in per_worker) / len(per_worker)))


# ---------------------------------------------------------------------------------------------
# worker
# ---------------------------------------------------------------------------------------------
def train_loop_per_worker(raw_config: dict) -> None:
    import ray.train
    import ray.train.torch
    from ray.train import Checkpoint

    config = WorkerConfig.model_validate(raw_config)
    tc = config.train
    ctx = ray.train.get_context()
    rank, world = ctx.get_world_rank(), ctx.get_world_size()
    torch.set_num_threads(max(1, int(tc.cpus_per_worker)))
    torch.manual_seed(int(tc.seed))

    # Resume (this run's latest checkpoint) > initial checkpoint (previous round) > fresh model.
    state = None
    resumed = ray.train.get_checkpoint()
    if resumed is not None:
        with resumed.as_directory() as d:
            state = read_checkpoint(d)
    elif config.init_checkpoint:
        state = read_checkpoint(config.init_checkpoint)
    net_params = NetParams.from_dict(state["model_config"]) if state else config.net
    model: torch.nn.Module = OdometryNet(**net_params.model_dump())  # wrapped (DDP) by prepare_model below
    if state:
        model.load_state_dict(state["model_state"])
    global_epoch = int(state["global_epoch"]) if state else 0
    history = list(state.get("history", [])) if state else []
    model = ray.train.torch.prepare_model(model)
    device = ray.train.torch.get_device()
    optimizer = make_optimizer(model, tc.lr, list(tc.betas))
    if state and state.get("optimizer_state"):
        optimizer.load_state_dict(state["optimizer_state"])
    del state

    lp = loss_params(tc)
    aug = augment_params(tc)
    cache = ScanCache(config.cache_root, config.preprocess, config.point_columns)
    loader = PairLoader(cache, net_params, tc.memory_cache_mb, lp.loss_source_points)
    shard = ray.train.get_dataset_shard("train")
    bs = int(tc.batch_size)
    target = int(config.target_epoch)
    mlf = _MlflowLogger(config.mlflow_uri, config.mlflow_run_id) if rank == 0 else None

    columns = None  # this worker's pair rows, read from its Ray Data shard once per run
    while global_epoch < target:
        lr = lr_for_epoch(global_epoch, tc.lr, tc.lr_after, tc.lr_drop_epoch)
        for g in optimizer.param_groups:
            g["lr"] = lr
        model.train()
        t0 = time.perf_counter()
        t_wall = time.time()  # epoch start; differences of consecutive starts include checkpointing
        if columns is None:
            columns = _read_shard(shard)
        n_rows = len(columns["root"])
        # Same seed on every rank and resume: the order depends on (seed, global epoch, rank) only.
        order = np.random.default_rng([int(tc.seed), global_epoch, rank]).permutation(n_rows)
        aug_rng = np.random.default_rng([int(tc.seed), global_epoch, rank, 1])  # augmentations, resumable
        t_compute = 0.0
        stats, sizes = [], []
        diverged = False
        for s in range(0, n_rows, bs):
            idx = order[s : s + bs]
            batch = loader.batch(
                columns["root"][idx], columns["sequence_id"][idx], columns["frame_src"][idx], columns["frame_tgt"][idx],
                list(columns["T_gt"][idx]), device,
            )
            t_step = time.perf_counter()
            try:
                stats.append(train_step(model, optimizer, batch, lp, aug, aug_rng))
            except Exception as exc:
                if _weights_finite(model) and not _non_finite_error(exc):
                    raise
                stats.append({"loss": float("nan")})  # the weights (or what they compute) are no longer finite
                diverged = True
            t_compute += time.perf_counter() - t_step
            sizes.append(len(idx))
            # the weights are the same on every rank (DDP averages the gradients); a NaN loss makes them NaN
            diverged = diverged or not _weights_finite(model) or not math.isfinite(float(stats[-1].get("loss", 0.0)))
            if diverged:
                break
        epoch_s = time.perf_counter() - t0
        global_epoch += 1
        if diverged:  # stop, and say so (the driver names the setting); no retry would fare better
            if rank == 0 and config.diverged_file:
                Path(config.diverged_file).write_text(json.dumps(
                    {"global_epoch": global_epoch, "lr": lr, "loss": str(stats[-1].get("loss"))}))
            return
        m = _mean_stats(stats, sizes)
        n_pairs = int(sum(sizes))
        if world > 1:  # every worker's statistics, by name, combined on each
            import torch.distributed as dist

            gathered: list = [None] * world
            dist.all_gather_object(gathered, EpochStats(m, n_pairs, epoch_s))
            e = combine_epoch_stats(gathered)
            m, n_pairs, epoch_s = e.metrics, e.pairs, e.epoch_s
        metrics = {
            "global_epoch": global_epoch,
            "epoch_start_time": t_wall,
            "lr": lr,
            "pairs": n_pairs,
            "epoch_s": epoch_s,
            "pairs_per_s": n_pairs / max(epoch_s, 1e-9),
            "compute_pairs_per_s": sum(sizes) / max(t_compute, 1e-9),
            "maxrss_mb": _maxrss_mb(),
            "cache_hits": loader.hits,
            "cache_misses": loader.misses,
            **m,
        }
        history.append({k: v for k, v in metrics.items() if isinstance(v, (int, float))})
        if rank == 0:
            with tempfile.TemporaryDirectory() as tmp:
                save_checkpoint(tmp, model, optimizer, net_params, config.preprocess.model_dump(), global_epoch, history)
                ray.train.report(metrics, checkpoint=Checkpoint.from_directory(tmp))
            assert mlf is not None  # built on rank 0
            mlf.log(metrics, global_epoch)
        else:
            ray.train.report(metrics)


def _read_shard(shard) -> dict[str, np.ndarray]:
    """All rows of this worker's shard as numpy columns (pair rows are a few bytes each)."""
    parts: dict[str, list] = {}
    for b in shard.iter_batches(batch_size=4096, batch_format="numpy"):
        for k, v in b.items():
            parts.setdefault(k, []).append(np.asarray(v))
    if not parts:
        return {k: np.zeros(0) for k in ("root", "sequence_id", "frame_src", "frame_tgt", "T_gt")}
    return {k: np.concatenate(v) for k, v in parts.items()}


class _MlflowLogger:
    """Rank-0 MLflow metrics through ``MlflowClient`` (no global active run in the worker)."""

    KEYS = ("loss", "p2p", "t_err_m", "r_err_deg", "weight_mean", "lr", "pairs_per_s", "epoch_s", "maxrss_mb")

    def __init__(self, uri: str | None, run_id: str | None):
        self.client = None
        self.run_id = run_id
        if uri and run_id:
            try:
                from mlflow.tracking import MlflowClient

                self.client = MlflowClient(tracking_uri=uri)
            except Exception as exc:  # tracking must never stop training
                logger.warning("MLflow unavailable (%s); training goes on without it", exc)

    def log(self, metrics: dict, step: int) -> None:
        if self.client is None or self.run_id is None:  # the client exists only with a run id
            return
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        ms = [Metric(f"train/{k}", float(metrics[k]), now, int(step)) for k in self.KEYS if k in metrics]
        try:
            self.client.log_batch(self.run_id, metrics=ms)
        except Exception as exc:
            logger.warning("MLflow log_batch failed (%s); training goes on", exc)


# ---------------------------------------------------------------------------------------------
# driver
# ---------------------------------------------------------------------------------------------
def cache_root(cfg: Config) -> Path | None:
    # Shared with scoring and evaluation (they pass <root>/cache too): <root>/cache/<params hash>/…
    return cfg.root_path() / "cache" if cfg.preprocessing.cache else None


def scan_cache(cfg: Config) -> ScanCache:
    """Factory: the ScanCache of this config (``<root>/cache/preprocess``)."""
    return ScanCache(cache_root(cfg), preprocess_params(cfg.preprocessing), cfg.data.point_columns)


def _preprocess_batch(batch: dict, cache: ScanCache) -> dict:
    """Ray Data task: fill the scan cache for a batch of (root, sequence_id, frame)."""
    for r, s, f in zip(batch["root"], batch["sequence_id"], batch["frame"], strict=True):
        cache.get(str(r), str(s), int(f))
    return {"n": np.asarray([len(batch["root"])])}


def warm_cache(cache: ScanCache, pair_rows: list[dict], parallel: bool = True) -> int:
    """Preprocess (in parallel, Ray Data tasks) every scan of ``pair_rows`` not yet cached; -> count."""
    if cache.dir is None:
        return 0
    scans = {(r["root"], r["sequence_id"], f) for r in pair_rows for f in (r["frame_src"], r["frame_tgt"])}
    missing = [{"root": a, "sequence_id": b, "frame": c} for a, b, c in sorted(scans) if not cache.has(a, b, c)]
    if not missing:
        return 0
    t0 = time.perf_counter()
    if parallel and len(missing) > 16:
        import ray

        # ray's stubs take a one-argument UDF; the cache comes through fn_kwargs
        ds = ray.data.from_items(missing).map_batches(_preprocess_batch, fn_kwargs={"cache": cache}, batch_size=16,  # type: ignore[arg-type]
                                                      num_cpus=1)
        ds.materialize()
    else:
        _preprocess_batch({k: [m[k] for m in missing] for k in ("root", "sequence_id", "frame")}, cache)
    logger.info("preprocessed %d scans in %.1f s into %s", len(missing), time.perf_counter() - t0, cache.dir)
    return len(missing)


def _mlflow_run(cfg: Config, run_name: str, mlflow_run_id: str | None) -> str | None:
    if not cfg.tracking.enabled:
        return None
    if mlflow_run_id:
        return mlflow_run_id
    try:
        from mlflow.tracking import MlflowClient

        client = MlflowClient(tracking_uri=cfg.mlflow_uri())
        exp = client.get_experiment_by_name(cfg.tracking.experiment)
        exp_id = exp.experiment_id if exp else client.create_experiment(cfg.tracking.experiment)
        run = client.create_run(exp_id, run_name=run_name, tags={"activelo.kind": "train"})
        from mlflow.entities import Param

        from activelo_dist.config import flat_params

        params = [Param(k, str(v)[:500]) for k, v in flat_params(cfg).items() if k.startswith(("model.", "train.", "preprocessing."))]
        client.log_batch(run.info.run_id, params=params)
        return run.info.run_id
    except Exception as exc:
        logger.warning("MLflow run could not be created at %s (%s); training without tracking", cfg.mlflow_uri(), exc)
        return None


def augment_params(train_cfg: TrainConfig) -> dict:
    """Factory: the augmentation keys of the ``train`` section (``train_step``'s ``aug``)."""
    keys = ("aug_yaw_deg", "aug_translation_m", "init_perturb_prob", "init_perturb_m", "init_perturb_deg")
    return {k: float(getattr(train_cfg, k)) for k in keys}


class WorkerConfig(Section):
    """Everything a training worker builds from: the config's sections it needs and this run's
    values (plain values: it travels to Ray Train workers).

    Ray Train hands the worker a dict (``model_dump``); ``WorkerConfig.model_validate`` turns it back
    into this type at the start of ``train_loop_per_worker``, so a missing or misspelled key fails
    there, at once."""

    model_config = ConfigDict(frozen=True)

    train: TrainConfig
    net: NetParams
    preprocess: PreprocessParams
    cache_root: str | None
    point_columns: int
    target_epoch: int
    init_checkpoint: str | None = None
    mlflow_uri: str | None = None
    mlflow_run_id: str | None = None
    diverged_file: str = ""  # where rank 0 writes what happened when the weights stop being finite


def loop_config(cfg: Config, target_epoch: int, init_checkpoint: str | None, mlflow_run_id: str | None) -> WorkerConfig:
    """The worker's configuration, from the config sections."""
    cr = cache_root(cfg)
    return WorkerConfig(
        train=cfg.train,
        net=model_params(cfg.model),
        preprocess=preprocess_params(cfg.preprocessing),
        cache_root=None if cr is None else str(cr),
        point_columns=cfg.data.point_columns,
        target_epoch=int(target_epoch),
        init_checkpoint=init_checkpoint,
        mlflow_uri=cfg.mlflow_uri() if mlflow_run_id else None,
        mlflow_run_id=mlflow_run_id,
    )


@dataclass(frozen=True)
class TrainResult:
    """What ``train_model`` returns; the driver shares it between runs as
    ``shared_training/<key>.json`` (``to_json``/``from_json``, the same keys)."""

    checkpoint: str  # the directory holding model.pt
    global_epoch: int
    loss: float  # the last epoch's mean loss (NaN when no epoch ran)
    pairs: int  # training pairs per epoch
    wall_s: float
    history: list[dict]  # this call's epochs (per-epoch metrics)
    mlflow_run_id: str | None
    run_name: str

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict, source: str | Path = "") -> TrainResult:
        names = [f.name for f in fields(cls)]
        missing = [k for k in names if k not in d]
        if missing:
            raise DataError(f"{source or 'training result'}: not a training result (missing {missing})")
        return cls(str(d["checkpoint"]), int(d["global_epoch"]), float(d["loss"]), int(d["pairs"]), float(d["wall_s"]),
                   list(d["history"]), d["mlflow_run_id"], str(d["run_name"]))


def train_model(
    cfg: Config,
    catalog_path: str | Path,
    sequence_ids: list[str],
    epochs: int,
    init_checkpoint: str | None,
    run_name: str,
    mlflow_run_id: str | None = None,
) -> TrainResult:
    """Train ``epochs`` more epochs on the pairs of ``sequence_ids`` (continuing ``init_checkpoint``).

    Running again with the same ``run_name`` resumes that run from its latest checkpoint up to
    the same target epoch.
    """
    import ray
    from ray.train import CheckpointConfig, FailureConfig, RunConfig, ScalingConfig
    from ray.train.torch import TorchTrainer

    from activelo_dist.pipeline.ray_utils import init_ray
    from activelo_dist.pipeline.train_backend import LoopbackTorchConfig

    t0 = time.perf_counter()
    # The Train controller polls its workers every 2 s by default; a round of a few seconds of
    # training on a small machine spends most of its time waiting on that. 0.25 s costs nothing.
    os.environ.setdefault("RAY_TRAIN_HEALTH_CHECK_INTERVAL_S", "0.25")
    if epochs < 0:
        raise DataError(f"train_model: epochs must be >= 0, got {epochs}")
    init_ray(cfg.ray)
    rows = training_pairs(str(catalog_path), list(sequence_ids), cfg.train.pair_stride, cfg.train.max_pairs_per_sequence,
                          cfg.data.point_columns)
    if not rows:
        raise DataError(f"{catalog_path}: sequences {list(sequence_ids)[:10]} have no consecutive scan pairs to train on")
    if len(rows) < cfg.train.num_workers:
        raise DataError(f"{catalog_path}: {len(rows)} training pairs for {cfg.train.num_workers} workers; "
                        "every worker needs at least one pair (lower train.num_workers)")
    cache = scan_cache(cfg)
    warm_cache(cache, rows)

    init_epoch = 0
    if init_checkpoint:
        init_epoch = int(read_checkpoint(init_checkpoint).get("global_epoch", 0))
    target = init_epoch + int(epochs)
    run_id = _mlflow_run(cfg, run_name, mlflow_run_id)
    storage = cfg.root_path() / "ray_results"
    diverged_file = storage / f".{run_name}.diverged.json"
    storage.mkdir(parents=True, exist_ok=True)
    diverged_file.unlink(missing_ok=True)
    trainer = TorchTrainer(
        train_loop_per_worker,
        train_loop_config={**loop_config(cfg, target, None if init_checkpoint is None else str(init_checkpoint),
                                         run_id).model_dump(), "diverged_file": str(diverged_file)},
        scaling_config=ScalingConfig(
            num_workers=cfg.train.num_workers,
            use_gpu=cfg.train.use_gpu,
            resources_per_worker={"CPU": cfg.train.cpus_per_worker, **({"GPU": 1} if cfg.train.use_gpu else {})},
        ),
        run_config=RunConfig(
            storage_path=str(storage),
            name=run_name,
            failure_config=FailureConfig(max_failures=cfg.train.max_failures),
            checkpoint_config=CheckpointConfig(num_to_keep=cfg.train.checkpoints_to_keep),
        ),
        torch_config=LoopbackTorchConfig(backend="nccl" if cfg.train.use_gpu else "gloo"),
        datasets={"train": ray.data.from_items(rows)},
    )
    result = trainer.fit()
    if result.error is not None:
        raise result.error
    if diverged_file.is_file():
        d = json.loads(diverged_file.read_text())
        diverged_file.unlink()
        raise ConfigError(f"training diverged in global epoch {d['global_epoch']}: the weights became non-finite "
                          f"(loss {d['loss']}) at learning rate {d['lr']}; lower train.lr (now {cfg.train.lr}) "
                          f"or train.lr_after (now {cfg.train.lr_after})")
    if result.checkpoint is None:
        if epochs == 0 and init_checkpoint:
            ckpt_dir = str(Path(init_checkpoint) if Path(init_checkpoint).is_dir() else Path(init_checkpoint).parent)
        else:
            raise StorageError(f"{storage / run_name}: training finished without a checkpoint")
    else:
        ckpt_dir = result.checkpoint.path
    ckpt = read_checkpoint(ckpt_dir)
    hist = [h for h in ckpt.get("history", []) if h.get("global_epoch", 0) > init_epoch]
    return TrainResult(
        checkpoint=str(ckpt_dir),
        global_epoch=int(ckpt["global_epoch"]),
        loss=float(hist[-1]["loss"]) if hist else float("nan"),
        pairs=len(rows),
        wall_s=time.perf_counter() - t0,
        history=hist,
        mlflow_run_id=run_id,
        run_name=run_name,
    )
