"""AIS scoring as a Ray Data job: pairs of the unselected sequences → per-sequence SRL/PIL.

catalog rows ──flat_map──► frame pairs ──map_batches(PairScorer, ActorPoolStrategy)──► pair scores
            ──groupby(sequence_id).map_groups──► one row per sequence ──► scores.parquet

The checkpoint is loaded once per actor. Pair scores are seeded per (round, sequence, pair) and
reduced per sequence in pair order, so the table does not depend on the number of actors or on
the order of batches.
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

from activelo_dist.config import Config
from activelo_dist.core.ais import sequence_score
from activelo_dist.data.catalog import read_catalog
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.pipeline.ray_utils import init_ray

logger = logging.getLogger(__name__)

SCORE_COLUMNS = ["sequence_id", "srl", "pil", "var_r", "var_t", "combined", "n_pairs", "round", "checkpoint_id"]


def expand_pairs(row: dict, stride: int = 1, max_pairs: int = 0, point_columns: int = 4) -> list[dict]:
    """Frame pairs (i, i+stride) of one sequence whose two scans are present."""
    seq = KittiSequence(row["root"], row["sequence_id"], point_columns)
    pairs = seq.consecutive_scan_pairs(1)[::stride]
    if max_pairs and len(pairs) > max_pairs:
        # evenly spread over the sequence, deterministic
        idx = np.linspace(0, len(pairs) - 1, max_pairs).round().astype(int)
        pairs = [pairs[i] for i in sorted(set(idx))]
    return [
        {"root": row["root"], "sequence_id": row["sequence_id"], "frame_i": i, "frame_j": j, "pair_index": k}
        for k, (i, j) in enumerate(pairs)
    ]


def reduce_sequence(group: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-sequence means of the pair statistics, summed in pair order (deterministic)."""
    order = np.argsort(group["pair_index"], kind="stable")
    out = {"sequence_id": np.asarray([group["sequence_id"][0]])}
    for key in ("srl", "pil", "var_r", "var_t"):
        vals = np.asarray(group[key], dtype=np.float64)[order]
        finite = vals[np.isfinite(vals)]
        out[key] = np.asarray([float(np.sum(finite) / len(finite)) if len(finite) else np.nan])
    out["n_pairs"] = np.asarray([len(order)], dtype=np.int64)
    return out


def scorer_kwargs(cfg: Config, checkpoint: str, round_idx: int, seed: int) -> dict:
    from dataclasses import asdict

    from activelo_dist.data.preprocess import preprocess_params

    return {
        "checkpoint": str(checkpoint),
        "cache_root": str(cfg.root_path() / "cache"),
        "preprocess": asdict(preprocess_params(cfg.preprocessing)),
        "params": {
            "aug_scale": cfg.ais.aug_scale,
            "n_augmentations": cfg.ais.n_augmentations,
            "seed": seed,
            "round_idx": round_idx,
        },
        "torch_threads": 1,
        "point_columns": cfg.data.point_columns,
    }


def score_sequences(
    cfg: Config,
    checkpoint: str,
    catalog: pa.Table,
    sequence_ids: list[str],
    round_idx: int,
    seed: int = 0,
    num_actors: int | None = None,
) -> pa.Table:
    """Score the given sequences with the checkpoint; one row per sequence (see SCORE_COLUMNS)."""
    init_ray(cfg.ray)
    if not sequence_ids:
        return _empty_scores()
    sub = catalog.filter(pc.is_in(catalog.column("sequence_id"), value_set=pa.array(sequence_ids)))
    sub = sub.select(["root", "sequence_id"])
    n_actors = num_actors or cfg.ais.num_actors
    stride, max_pairs, cols = cfg.ais.pair_stride, cfg.ais.max_pairs_per_sequence, cfg.data.point_columns
    t0 = time.perf_counter()
    ds = (
        ray.data.from_arrow(sub)
        .repartition(max(1, min(len(sequence_ids), 4 * n_actors)))
        .flat_map(lambda r: expand_pairs(r, stride, max_pairs, cols))
        .map_batches(
            _scorer_class(),
            fn_constructor_kwargs=scorer_kwargs(cfg, checkpoint, round_idx, seed),
            compute=ray.data.ActorPoolStrategy(size=n_actors),
            batch_size=cfg.ais.batch_size,
            num_cpus=1,
            # a dying actor is restarted and its batches retried: scores stay complete
            max_restarts=3,
            max_task_retries=3,
        )
        .groupby("sequence_id")
        .map_groups(reduce_sequence, batch_format="numpy")
    )
    table = ds.to_arrow_refs()
    table = pa.concat_tables(ray.get(table)) if table else _empty_scores()
    table = table.sort_by("sequence_id")
    missing = sorted(set(sequence_ids) - set(table.column("sequence_id").to_pylist()))
    if missing:
        # sequences without a single scan pair cannot be scored; they keep NaN (ranked last)
        logger.warning("round %d: %d sequences have no scan pair to score: %s", round_idx, len(missing), missing[:5])
        extra = pa.table({
            "sequence_id": missing,
            **{k: [float("nan")] * len(missing) for k in ("srl", "pil", "var_r", "var_t")},
            "n_pairs": pa.array([0] * len(missing), pa.int64()),
        })
        table = pa.concat_tables([table.select(extra.column_names), extra]).sort_by("sequence_id")
    combined = sequence_score(
        table.column("srl").to_numpy(), table.column("pil").to_numpy(),
        cfg.ais.srl_weight, cfg.ais.pil_weight, normalise=cfg.ais.normalise,
    )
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
    from activelo_dist.model.scoring import PairScorer

    return PairScorer


def _empty_scores() -> pa.Table:
    return pa.table({
        "sequence_id": pa.array([], pa.string()),
        **{k: pa.array([], pa.float64()) for k in ("srl", "pil", "var_r", "var_t")},
        "n_pairs": pa.array([], pa.int64()),
    })


def write_scores(table: pa.Table, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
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
    catalog = read_catalog(catalog_path)
    if not sequence_ids:
        pool = catalog.filter(pc.equal(catalog.column("split"), "pool"))
        sequence_ids = pool.column("sequence_id").to_pylist()
    table = score_sequences(cfg, checkpoint, catalog, sequence_ids, round_idx, seed=cfg.train.seed)
    write_scores(table, out_path)
    return table
