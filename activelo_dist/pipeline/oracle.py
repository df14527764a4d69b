"""The oracle's scoring job: the current model's true pose error on the remaining pool (a control).

The same Ray Data actor pool as AIS scoring (``pipeline/scoring.run_sequence_actors``), with
``model/oracle.OracleScorer``: per sequence the mean translation error (m) of the model's
predicted relative poses against ground truth on the same pairs AIS would score. Only the
``oracle`` strategy asks for it; it needs the pool's pose files, which AIS never reads.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from activelo_dist.config import Config
from activelo_dist.errors import DataError
from activelo_dist.pipeline.scoring import run_sequence_actors

logger = logging.getLogger(__name__)


FLOAT_COLUMNS = ("oracle_error", "oracle_r_err_deg", "oracle_reducible_m", "oracle_gain", "oracle_gain_dot")


def _empty() -> pa.Table:
    return pa.table({"sequence_id": pa.array([], pa.string()),
                     **{c: pa.array([], pa.float64()) for c in FLOAT_COLUMNS}, "n_pairs": pa.array([], pa.int64())})


def val_sequences(catalog: pa.Table) -> list[tuple[str, str]]:
    """``(root, sequence_id)`` of the catalog's ``val`` split: what ``oracle_gain`` measures against."""
    if "split" not in catalog.column_names:
        return []
    val = catalog.filter(pc.equal(catalog.column("split"), "val"))
    return list(zip(val.column("root").to_pylist(), val.column("sequence_id").to_pylist(), strict=True))


def _oracle_class():
    from activelo_dist.model.oracle import OracleScorer

    return OracleScorer


def oracle_scores(cfg: Config, checkpoint: str, catalog: pa.Table, sequence_ids, round_idx: int,
                  gain: bool | str = False) -> pa.Table:
    """One row per sequence: ``oracle_error`` (mean true translation error, m), ``oracle_r_err_deg``,
    ``oracle_reducible_m`` (mean distance to the loss's minimiser, m; ``model/oracle.py``),
    ``oracle_gain`` and ``oracle_gain_dot`` (``gain``: against the catalog's val split, True or
    "pooled" for the pooled val error, "log_sequence" for the mean log per val sequence; else NaN),
    n_pairs."""
    if len(sequence_ids) == 0:
        return _empty()
    t0 = time.perf_counter()
    extra: dict = {}
    if gain:
        val = val_sequences(catalog)
        if not val:
            raise DataError("strategy oracle_gain: the catalog has no 'val' split to measure the gain against")
        extra = {"gain_val": val, "gain_objective": "pooled" if gain is True else str(gain)}
    try:
        from activelo_dist.config import LossParams

        ids, table = run_sequence_actors(cfg, checkpoint, catalog, sequence_ids, round_idx, 0, _oracle_class(), _empty(),
                                         loss=LossParams.of(cfg.train).model_dump(), **extra)
    except Exception as exc:  # a pool without poses: say so in one line
        if "poses" in str(exc).lower():
            raise DataError(f"strategy oracle: the pool needs ground-truth poses ({' '.join(str(exc).split())[:300]})") from exc
        raise
    missing = ids.filter(pc.invert(pc.is_in(ids, value_set=table.column("sequence_id").combine_chunks()))).to_pylist()
    if missing:
        fill = pa.table({"sequence_id": missing, **{c: [float("nan")] * len(missing) for c in FLOAT_COLUMNS},
                         "n_pairs": pa.array([0] * len(missing), pa.int64())})
        table = pa.concat_tables([table, fill.cast(table.schema)]).sort_by("sequence_id")
    table = table.append_column("round", pa.array([round_idx] * len(table), pa.int64()))
    table = table.append_column("checkpoint_id", pa.array([Path(checkpoint).name] * len(table)))
    logger.info("round %d: oracle errors of %d sequences in %.1f s", round_idx, len(table), time.perf_counter() - t0)
    return table
