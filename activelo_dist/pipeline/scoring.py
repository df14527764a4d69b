"""AIS scoring as a Ray Data job: the unselected sequences → per-sequence SRL/PIL.

catalog rows (k blocks) ──map_batches(SequenceScorer, ActorPoolStrategy, ~16 pairs a batch)──►
    each actor expands a sequence into its frame pairs, scores them (streaming its scans through
    the preprocessed-scan cache) and reduces them ──► one row per sequence ──► scores.parquet

The checkpoint is loaded once per actor. Pair scores are seeded per (round, sequence, pair) and
reduced in pair order inside one sequence, so the table does not depend on the number of actors
or the order of batches. The unit of work is a sequence, so nothing is shuffled (an all-to-all
stage would need CPUs that a full actor pool holds on a small machine) and an actor's memory is
bounded by one sequence's pair statistics plus two scans. A batch holds as many sequences as
make about ``ais.batch_size`` pairs, the actor's forward batch (one for real sequences of tens
of pairs, tens for tiny ones): one sequence a batch cost several ms of Ray Data bookkeeping per
sequence (benchmarks/perf/pool_scale.py), more than scoring a short sequence.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import ray

from activelo_dist.config import Config, PairScoring
from activelo_dist.data.outputs import temp_path
from activelo_dist.pipeline.features import rows_per_batch
from activelo_dist.pipeline.ray_utils import init_ray

logger = logging.getLogger(__name__)

SCORE_COLUMNS = ["sequence_id", "srl", "pil", "var_r", "var_t", "combined", "n_pairs", "round", "checkpoint_id"]


def scorer_kwargs(cfg: Config, checkpoint: str, round_idx: int, seed: int) -> dict:
    from activelo_dist.data.preprocess import preprocess_params
    from activelo_dist.pipeline.train import cache_root

    root = cache_root(cfg)  # the same preprocessed-scan cache as training
    return {
        "checkpoint": str(checkpoint),
        "cache_root": None if root is None else str(root),
        "preprocess": preprocess_params(cfg.preprocessing).model_dump(),
        "params": {**PairScoring.of(cfg.ais).model_dump(), "seed": seed, "round_idx": round_idx},  # ScoreParams
        "torch_threads": 1,
        "point_columns": cfg.data.point_columns,
        "pairs_per_forward": cfg.ais.batch_size,
    }


def run_sequence_actors(cfg: Config, checkpoint: str, catalog: pa.Table, sequence_ids, round_idx: int, seed: int,
                        actor_cls, empty: pa.Table, num_actors: int | None = None, **extra) -> tuple[pa.Array, pa.Table]:
    """The scoring job's Ray Data stage: catalog rows of ``sequence_ids`` through an actor pool of
    ``actor_cls`` (a ``PairScorer``); returns the ids asked and one row per sequence scored, with
    ``empty``'s schema, sorted by id."""
    init_ray(cfg.ray)
    if isinstance(sequence_ids, pa.ChunkedArray):
        ids = sequence_ids.combine_chunks()
    elif isinstance(sequence_ids, pa.Array):
        ids = sequence_ids
    else:
        ids = pa.array(list(sequence_ids), pa.string())
    sub = catalog.filter(pc.is_in(catalog.column("sequence_id"), value_set=ids))
    batch = rows_per_batch(sub, cfg.ais.pair_stride, cfg.ais.max_pairs_per_sequence, cfg.ais.batch_size)
    sub = sub.select(["root", "sequence_id"])
    n_actors = num_actors or cfg.ais.num_actors
    # k blocks of sequences: enough for every actor to get work, few enough to stay cheap
    n = len(sub)
    k = max(1, min(n, max(4 * n_actors, n // 256)))
    edges = np.linspace(0, n, k + 1).round().astype(int)
    blocks = [sub.slice(a, b - a) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]
    kwargs = scorer_kwargs(cfg, checkpoint, round_idx, seed)
    kwargs.update(stride=cfg.ais.pair_stride, max_pairs=cfg.ais.max_pairs_per_sequence, **extra)
    ds = ray.data.from_arrow(blocks).map_batches(
        actor_cls,
        fn_constructor_kwargs=kwargs,
        compute=ray.data.ActorPoolStrategy(size=n_actors),
        batch_size=max(1, min(batch, n // max(1, k))),
        num_cpus=cfg.ais.cpus_per_actor,
        # a dying actor is restarted and its batches retried: scores stay complete
        max_restarts=3,
        max_task_retries=3,
    )
    out = [t for t in ray.get(ds.to_arrow_refs()) if t.num_rows]
    table = pa.concat_tables(out, promote_options="default") if out else empty
    return ids, table.select(empty.schema.names).cast(empty.schema).sort_by("sequence_id")


def score_sequences(
    cfg: Config,
    checkpoint: str,
    catalog: pa.Table,
    sequence_ids: list[str] | pa.Array,
    round_idx: int,
    seed: int = 0,
    num_actors: int | None = None,
) -> pa.Table:
    """Score the given sequences with the checkpoint; one row per sequence (see SCORE_COLUMNS)."""
    if len(sequence_ids) == 0:
        init_ray(cfg.ray)
        return _empty_scores()
    t0 = time.perf_counter()
    ids, table = run_sequence_actors(cfg, checkpoint, catalog, sequence_ids, round_idx, seed, _scorer_class(),
                                     _empty_scores(), num_actors, fault_dir=str(cfg.root_path() / ".fault"))
    n_actors = num_actors or cfg.ais.num_actors
    missing = ids.filter(pc.invert(pc.is_in(ids, value_set=table.column("sequence_id").combine_chunks()))).to_pylist()
    if missing:
        # sequences without a single scan pair cannot be scored; they keep NaN (ranked last)
        logger.warning("round %d: %d sequences have no scan pair to score: %s", round_idx, len(missing), missing[:5])
        extra = pa.table({
            "sequence_id": missing,
            **{k: [float("nan")] * len(missing) for k in ("srl", "pil", "var_r", "var_t")},
            "n_pairs": pa.array([0] * len(missing), pa.int64()),
        })
        table = pa.concat_tables([table.select(extra.column_names), extra]).sort_by("sequence_id")
    from activelo_dist.pipeline.strategies import eq17

    # the same Eq. 17 the activelo strategy selects by (one implementation)
    combined = eq17(table.column("srl").to_numpy(), table.column("pil").to_numpy(),
                    cfg.ais.srl_weight, cfg.ais.pil_weight, cfg.ais.pil_floor)
    table = table.append_column("combined", pa.array(combined))
    table = table.append_column("round", pa.array([round_idx] * len(table), pa.int64()))
    table = table.append_column("checkpoint_id", pa.array([Path(checkpoint).name] * len(table)))
    n_pairs = int(pc.sum(table.column("n_pairs")).as_py() or 0)
    logger.info(
        "round %d: scored %d sequences (%d pairs) with %d actor(s) in %.1f s",
        round_idx, len(table), n_pairs, n_actors, time.perf_counter() - t0,
    )
    return table.select(SCORE_COLUMNS)


def _scorer_class():
    from activelo_dist.model.scoring import SequenceScorer

    return SequenceScorer


def _empty_scores() -> pa.Table:
    return pa.table({
        "sequence_id": pa.array([], pa.string()),
        **{k: pa.array([], pa.float64()) for k in ("srl", "pil", "var_r", "var_t")},
        "n_pairs": pa.array([], pa.int64()),
    })


def write_scores(table: pa.Table, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def score_pool(
    cfg: Config,
    checkpoint: str,
    catalog_path: str | Path,
    sequence_ids: list[str] | None,
    round_idx: int,
    out_path: str | Path,
) -> pa.Table:
    """Job entry: score ``sequence_ids`` (default: every pool sequence) and write scores.parquet."""
    from activelo_dist.data.catalog import Catalog

    catalog = Catalog.read(catalog_path)
    if not sequence_ids:
        sequence_ids = catalog.pool().ids()
    table = score_sequences(cfg, checkpoint, catalog.table, sequence_ids, round_idx, seed=cfg.train.seed)
    write_scores(table, out_path)
    return table
