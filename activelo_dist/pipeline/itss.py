"""ITSS on the driver: features → pool scores → intervals → selection → JSON + MLflow.

``run_itss(cfg, catalog_path, u, out_path)``:

1. catalog rows with ``domain == itss.domain`` and ``split == "pool"`` (the paper's S_ge);
2. per-sequence features from the cache (``features.parquet`` keyed by catalog + parameter
   hash) or from the Ray Data job (``pipeline.features.compute_features``);
3. sequences whose features failed (or have no scan pair, so no s_o) are quarantined and
   listed in the output (``data.strict`` turns that into an error);
4. pool-level scores F_Var + F_Impor (Eq. 8-9) with the configured normalisation;
5. equal-count intervals of s_o and v̄, then the exact selection (Eq. 10; core/itss.py)
   or, with ``itss.budget_kind`` frames/metres, the knapsack with its optimality gap;
6. ``SELECTION.json`` and ``features.parquet`` written, both logged to MLflow (run "itss").

``candidates_from_dataset`` is the cluster path of the reduction: every Ray Data block
computes its candidates (top u + best per cell), the driver merges them; only two columns
(s_o, v̄) and the five score terms are ever needed whole on the driver, for the interval edges
and the normalisation statistics.
"""

from __future__ import annotations

import logging
import time
from dataclasses import MISSING, asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import pyarrow as pa

from activelo_dist.config import Config
from activelo_dist.core.itss import select
from activelo_dist.core.selection import (
    Candidates,
    Intervals,
    SelectionResult,
    make_intervals,
    merge_candidates,
    select_knapsack,
    shard_candidates,
    solve_candidates,
)
from activelo_dist.core.trajectory import diversity_scores, pool_term_stats, raw_terms
from activelo_dist.data.catalog import read_catalog
from activelo_dist.data.features_io import FeatureParams, feature_params_from_config
from activelo_dist.data.outputs import write_json
from activelo_dist.errors import DataError, SelectionError
from activelo_dist.pipeline.features import (
    DRIVER_COLUMNS,
    cache_key,
    compute_features_to_file,
    read_cached_features,
    rewrite_features,
)

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------
# Pool scores (Eq. 8-9)
# ---------------------------------------------------------------------------------------------
def _col(table: pa.Table, name: str) -> np.ndarray:
    return table.column(name).to_numpy(zero_copy_only=False).astype(np.float64)


def table_terms(table: pa.Table, total_length_m: float | None = None) -> dict[str, np.ndarray]:
    return raw_terms(_col(table, "theta_std"), _col(table, "l_std"), _col(table, "v_std"),
                     _col(table, "turn_speed_sum"), _col(table, "length_m"), total_length_m)


def add_pool_scores(table: pa.Table, lambdas, normalisation: str) -> tuple[pa.Table, dict]:
    """Append F_var, F_impor, score and the normalised terms; returns (table, stats)."""
    terms = table_terms(table)
    stats = pool_term_stats(terms, normalisation)
    F_var, F_impor = diversity_scores(terms, tuple(lambdas), stats)
    for name in ("F_var", "F_impor", "score", "length_share"):
        if name in table.column_names:
            table = table.drop_columns([name])
    table = table.append_column("length_share", pa.array(terms["length_share"]))
    table = table.append_column("F_var", pa.array(F_var))  # Eq. 8
    table = table.append_column("F_impor", pa.array(F_impor))  # Eq. 9
    table = table.append_column("score", pa.array(F_var + F_impor))  # Eq. 10 coefficient
    return table, {k: {"shift": v[0], "scale": v[1]} for k, v in stats.items()}


# ---------------------------------------------------------------------------------------------
# Cluster path of the reduction
# ---------------------------------------------------------------------------------------------
def _candidate_batch(batch: pa.Table, lambdas, stats, so_edges, v_edges, u: int, total_length_m: float) -> pa.Table:
    """Ray Data UDF: one block of the features table → its candidates (with the block size)."""
    terms = table_terms(batch, total_length_m)
    F_var, F_impor = diversity_scores(terms, tuple(lambdas), {k: tuple(v) for k, v in stats.items()})
    so_cell = np.searchsorted(so_edges, _col(batch, "s_o"), side="right")
    v_cell = np.searchsorted(v_edges, _col(batch, "v_mean"), side="right")
    idx = batch.column("row_index").to_numpy(zero_copy_only=False).astype(np.int64)
    c = shard_candidates(F_var + F_impor, so_cell, v_cell, k=u, index=idx)
    shard = int(idx.min()) if len(idx) else -1
    return pa.table({"index": c.index, "score": c.score, "so_cell": c.so_cell, "v_cell": c.v_cell,
                     "shard": np.full(len(c), shard, dtype=np.int64), "shard_n": np.full(len(c), c.n_total, dtype=np.int64)})


def candidates_from_dataset(ds, u: int, lambdas, stats: dict, so_edges: np.ndarray, v_edges: np.ndarray,
                            total_length_m: float, batch_size: int = 100_000) -> Candidates:
    """Candidates of a Ray Dataset of feature rows (needs row_index, the score terms, s_o, v_mean)."""
    import ray

    out = ds.map_batches(
        _candidate_batch, batch_size=batch_size, batch_format="pyarrow",
        fn_kwargs={"lambdas": list(lambdas), "stats": {k: list(v) for k, v in stats.items()},
                   "so_edges": np.asarray(so_edges), "v_edges": np.asarray(v_edges), "u": int(u),
                   "total_length_m": float(total_length_m)},
    )
    tables = [t for t in ray.get(list(out.to_arrow_refs())) if t.num_rows]
    if not tables:
        raise SelectionError("the features dataset is empty: no sequence to select")
    cand = pa.concat_tables(tables)
    parts = []
    shard = cand.column("shard").to_numpy()
    for s in np.unique(shard):
        m = shard == s
        sub = cand.filter(pa.array(m))
        parts.append(Candidates(sub.column("index").to_numpy(), sub.column("score").to_numpy(),
                                sub.column("so_cell").to_numpy().astype(np.int32), sub.column("v_cell").to_numpy().astype(np.int32),
                                int(u), int(sub.column("shard_n")[0].as_py())))
    return merge_candidates(parts)


def select_distributed(ds, u: int, n_intervals: int, lambdas, normalisation: str,
                       interval_kind: str = "equal_count") -> tuple[SelectionResult, Intervals, Intervals]:
    """Exact selection over a Ray Dataset of features: only 7 columns are gathered whole."""
    import ray

    cols = ["s_o", "v_mean", "theta_std", "l_std", "v_std", "turn_speed_sum", "length_m"]
    small = pa.concat_tables(ray.get(list(ds.select_columns(cols).to_arrow_refs())))
    so_iv = make_intervals(_col(small, "s_o"), n_intervals, "s_o", interval_kind)
    v_iv = make_intervals(_col(small, "v_mean"), n_intervals, "v_mean", interval_kind)
    total_length = float(np.sum(_col(small, "length_m")))
    stats = pool_term_stats(table_terms(small), normalisation)
    cands = candidates_from_dataset(ds, u, lambdas, stats, so_iv.edges, v_iv.edges, total_length)
    return solve_candidates(cands, u, so_iv.n, v_iv.n), so_iv, v_iv


# ---------------------------------------------------------------------------------------------
# The driver
# ---------------------------------------------------------------------------------------------
def pool_rows(catalog: pa.Table, domain: str, source: str) -> pa.Table:
    """Catalog rows of the ITSS pool: split == pool and domain == itss.domain."""
    from activelo_dist.data.catalog import Catalog

    pool = Catalog(catalog, source, validated=True).pool().domain(domain).table
    if pool.num_rows == 0:
        have = sorted(set(zip(catalog.column("split").to_pylist(), catalog.column("domain").to_pylist(), strict=True)))
        raise SelectionError(
            f"{source}: no sequence has split == 'pool' and domain == {domain!r}; the catalog has (split, domain) "
            f"pairs {have}; set itss.domain accordingly"
        )
    return pool


def _features_path(cfg: Config, out_path: Path, key: str) -> Path:
    if cfg.itss.features_cache == "root":
        return cfg.root_path() / "features" / key / "features.parquet"
    return out_path.parent / "features.parquet"


def load_or_compute_features(cfg: Config, pool: pa.Table, features_path: Path, params: FeatureParams, key: str,
                             use_ray: bool = True) -> tuple[pa.Table, bool]:
    """The driver's columns (``DRIVER_COLUMNS``) of the pool's features, from the cache or computed
    into it (``features_path``, written before the selection: a failed selection keeps them)."""
    cached = read_cached_features(features_path, key, DRIVER_COLUMNS)
    if cached is not None:
        logger.info("features: reusing %s (%d sequences)", features_path, cached.num_rows)
        return cached, True
    table = compute_features_to_file(pool, params, features_path, key, use_ray=use_ray, ray_cfg=cfg.ray)
    return table, False


def _quarantine(table: pa.Table, strict: bool) -> tuple[np.ndarray, list[dict]]:
    """Mask of usable rows and the list of excluded sequences with the reason."""
    err = np.asarray([e != "" for e in table.column("error").to_pylist()])
    so = _col(table, "s_o")
    bad = err | ~np.isfinite(so)
    excluded = []
    for i in np.flatnonzero(bad):
        sid = table.column("sequence_id")[int(i)].as_py()
        why = table.column("error")[int(i)].as_py() or (
            f"no pair of present scans at frame_stride {table.column('param_frame_stride')[int(i)].as_py()} (s_o undefined)")
        excluded.append({"sequence_id": sid, "reason": why})
    if excluded:
        msg = "; ".join(f"{e['sequence_id']}: {e['reason']}" for e in excluded[:5])
        if strict:
            raise DataError(f"{len(excluded)} pool sequence(s) have no usable features (data.strict): {msg}")
        logger.warning("quarantined %d sequence(s) without usable features: %s", len(excluded), msg)
    return ~bad, excluded


def _log_mlflow(cfg: Config, params: dict, metrics: dict, artifacts: list[Path]) -> str | None:
    if not cfg.tracking.enabled:
        return None
    import mlflow

    uri = cfg.mlflow_uri()
    if uri.startswith("sqlite:///"):
        Path(uri[len("sqlite:///"):]).parent.mkdir(parents=True, exist_ok=True)
    mlflow.set_tracking_uri(uri)
    exp = mlflow.get_experiment_by_name(cfg.tracking.experiment)
    if exp is None:
        art = (cfg.root_path() / "mlartifacts").as_uri() if uri.startswith("sqlite") else None
        mlflow.create_experiment(cfg.tracking.experiment, artifact_location=art)
    mlflow.set_experiment(cfg.tracking.experiment)
    # nested when a caller (e.g. the active-learning driver) already has a run open
    with mlflow.start_run(run_name="itss", nested=mlflow.active_run() is not None) as run:
        mlflow.log_params({k: (str(v)[:500]) for k, v in params.items()})
        mlflow.log_metrics({k: float(v) for k, v in metrics.items() if v is not None and np.isfinite(v)})
        for a in artifacts:
            mlflow.log_artifact(str(a))
        return run.info.run_id


@dataclass
class _Scored:
    """The ITSS pool after quarantine, scored, with its interval cells."""

    full: pa.Table  # every pool row, quarantined ones too
    usable: np.ndarray  # [n_full] bool
    excluded: list[dict]
    table: pa.Table  # the usable rows with scores
    stats: dict
    so_iv: Intervals
    v_iv: Intervals
    so_cell: np.ndarray
    v_cell: np.ndarray

    @property
    def score(self) -> np.ndarray:
        return _col(self.table, "score")


def _score_pool(cfg: Config, full: pa.Table, catalog_path: Path) -> _Scored:
    """Quarantine, Eq. 8-11 scores, and the s_o / v_mean interval cells of every usable sequence."""
    it = cfg.itss
    usable, excluded = _quarantine(full, cfg.data.strict)
    table = full.filter(pa.array(usable))
    if table.num_rows == 0:
        first = f" (first: {excluded[0]['sequence_id']}: {excluded[0]['reason']})" if excluded else ""
        raise SelectionError(f"{catalog_path}: every pool sequence was quarantined{first}; see the warnings above")
    table, stats = add_pool_scores(table, it.lambdas, it.normalisation)
    so_iv = make_intervals(_col(table, "s_o"), it.n_intervals, "s_o", it.interval_kind)
    v_iv = make_intervals(_col(table, "v_mean"), it.n_intervals, "v_mean", it.interval_kind)
    return _Scored(full, usable, excluded, table, stats, so_iv, v_iv, so_iv.labels(_col(table, "s_o")),
                   v_iv.labels(_col(table, "v_mean")))


def _solve(cfg: Config, sc: _Scored, u: int):
    """The integer program: exactly u sequences, or a frame / length budget (knapsack)."""
    it = cfg.itss
    if it.budget_kind == "sequences":
        return select(sc.score, sc.so_cell, sc.v_cell, u, sc.so_iv.n, sc.v_iv.n, time_limit_s=it.time_limit_s)
    if not it.budget > 0:
        raise SelectionError(f"itss.budget_kind = {it.budget_kind!r} needs itss.budget > 0 ({it.budget_kind}), got {it.budget}")
    costs = _col(sc.table, "n_frames" if it.budget_kind == "frames" else "length_m")
    return select_knapsack(sc.score, costs, it.budget, sc.so_cell, sc.v_cell, sc.so_iv.n, sc.v_iv.n,
                           time_limit_s=it.time_limit_s, mip_rel_gap=it.mip_rel_gap)


def _feature_columns(sc: _Scored, selected: np.ndarray) -> dict[str, np.ndarray]:
    """What features.parquet gets after the selection, per pool row (quarantined ones too, so the
    cache stays complete): the scores and cells (NaN / -1 where excluded) and the selection flag."""
    sel_flag = np.zeros(sc.table.num_rows, dtype=bool)
    sel_flag[selected] = True
    where = np.flatnonzero(sc.usable)
    out = {}
    for name, arr, fill in (("length_share", None, np.nan), ("F_var", None, np.nan), ("F_impor", None, np.nan),
                            ("score", None, np.nan), ("so_interval", sc.so_cell, -1), ("v_interval", sc.v_cell, -1),
                            ("selected", sel_flag, False)):
        vals = _col(sc.table, name) if arr is None else np.asarray(arr)
        col = np.full(sc.full.num_rows, fill, dtype=vals.dtype if fill is not np.nan else np.float64)
        col[where] = vals
        out[name] = col
    return out


@dataclass
class ItssResult:
    """The ITSS selection: ``activelo itss``'s JSON, what the driver reads, what a job prints.

    ``to_json``/``from_json`` keep the file's keys (``mlflow_run_id`` only once a run is logged).
    """

    selected: list[str]
    objective: float
    status: str
    u: int
    method: str
    budget_kind: str
    budget: float | None
    bound: float | None
    gap: float | None
    pool_size: int
    excluded: list[dict]
    intervals: dict
    n_variables: int
    n_fixed: int
    n_candidates: int
    solve_seconds: float
    lambdas: list[float]
    normalisation: str
    normalisation_stats: dict
    feature_params: dict
    features_path: str
    features_reused: bool
    catalog: str
    scores: dict[str, float]  # the selected sequences' Eq. 10 scores
    sequences: list[dict]  # per selected sequence: score, F_var, F_impor, s_o, v_mean, cells
    seconds: float = 0.0
    mlflow_run_id: str | None = None
    # usable pool sequences per trajectory source ("gt", "estimated:<method>"); the selected ones
    # carry theirs in ``sequences``
    trajectory_sources: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict:
        d = asdict(self)
        if d["mlflow_run_id"] is None:
            del d["mlflow_run_id"]
        return d

    @classmethod
    def from_json(cls, d: dict, source: str | Path = "") -> ItssResult:
        names = [f.name for f in fields(cls)]
        required = [f.name for f in fields(cls) if f.default is MISSING]
        missing = [k for k in required if k not in d]
        if missing:
            raise DataError(f"{source or 'ITSS selection'}: not an ITSS selection (missing {missing})")
        return cls(**{k: d[k] for k in names if k in d})


def _result(cfg: Config, sc: _Scored, res, u: int, params: FeatureParams, features_path: Path, reused: bool,
            catalog_path: Path) -> ItssResult:
    """The selection (``activelo itss``'s output and what the driver reads)."""
    it, table, score = cfg.itss, sc.table, sc.score
    ids = table.column("sequence_id").to_pylist()
    sources = (table.column("trajectory_source").to_pylist() if "trajectory_source" in table.column_names
               else ["gt"] * len(ids))
    return ItssResult(
        selected=[ids[i] for i in res.selected],
        objective=res.objective,
        status=res.status,
        u=u if it.budget_kind == "sequences" else len(res.selected),
        method=res.method,
        budget_kind=it.budget_kind,
        budget=it.budget if it.budget_kind != "sequences" else None,
        bound=res.bound,
        gap=res.gap,
        pool_size=int(table.num_rows),
        excluded=sc.excluded,
        intervals={"kind": it.interval_kind, "s_o": sc.so_iv.as_dict(), "v_mean": sc.v_iv.as_dict()},
        n_variables=res.n_variables,
        n_fixed=res.n_fixed,
        n_candidates=res.n_candidates,
        solve_seconds=res.solve_time_s,
        lambdas=list(it.lambdas),
        normalisation=it.normalisation,
        normalisation_stats=sc.stats,
        feature_params=params.as_dict(),
        features_path=str(features_path),
        features_reused=reused,
        catalog=str(catalog_path),
        scores={ids[i]: float(score[i]) for i in res.selected},
        sequences=[
            {"sequence_id": ids[i], "score": float(score[i]), "F_var": float(_col(table, "F_var")[i]),
             "F_impor": float(_col(table, "F_impor")[i]), "s_o": float(_col(table, "s_o")[i]),
             "v_mean": float(_col(table, "v_mean")[i]), "so_interval": int(sc.so_cell[i]),
             "v_interval": int(sc.v_cell[i]), "trajectory_source": sources[i]}
            for i in res.selected
        ],
        trajectory_sources={k: sources.count(k) for k in sorted(set(sources))},
    )


def run_itss(cfg: Config, catalog_path: str | Path, u: int | None, out_path: str | Path,
             use_ray: bool = True) -> ItssResult:
    """Select the initial training set; write ``out_path`` (JSON) and return it."""
    t_start = time.perf_counter()
    catalog_path, out_path = Path(catalog_path), Path(out_path)
    it = cfg.itss
    u = int(it.u if u is None else u)
    pool = pool_rows(read_catalog(catalog_path), it.domain, str(catalog_path))
    params = feature_params_from_config(it, cfg.data)
    key = cache_key(pool, params)
    features_path = _features_path(cfg, out_path, key)
    full, reused = load_or_compute_features(cfg, pool, features_path, params, key, use_ray=use_ray)
    sc = _score_pool(cfg, full, catalog_path)
    res = _solve(cfg, sc, u)
    rewrite_features(features_path, key, _feature_columns(sc, res.selected), sc.full.column("row_index").to_numpy(),
                     {"normalisation_stats": sc.stats, "lambdas": list(it.lambdas), "normalisation": it.normalisation})
    result = _result(cfg, sc, res, u, params, features_path, reused, catalog_path)
    result.seconds = time.perf_counter() - t_start
    write_json(out_path, result.to_json(), "activelo itss")  # the selection is on disk before MLflow is tried

    mlflow_params = {f"itss.{k}": v for k, v in it.model_dump(mode="json").items()}
    mlflow_params.update({"itss.u_requested": u, "features.params_hash": params.hash(), "features.key": key,
                          "catalog": str(catalog_path)})
    metrics = {"objective": res.objective, "n_selected": len(result.selected), "pool_size": sc.table.num_rows,
               "n_excluded": len(sc.excluded), "solve_seconds": res.solve_time_s, "gap": res.gap}
    run_id = _log_mlflow(cfg, mlflow_params, metrics, [out_path, features_path])
    if run_id:
        result.mlflow_run_id = run_id
        write_json(out_path, result.to_json(), "activelo itss")
    logger.info("ITSS selected %s (objective %.4f, %s) from %d sequences", result.selected, res.objective,
                res.status, sc.table.num_rows)
    return result
