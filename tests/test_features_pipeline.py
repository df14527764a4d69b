"""ITSS pipeline: Ray Data feature job, driver-side selection, cache, MLflow, CLI."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from activelo_dist.config import load_config
from activelo_dist.core.itss import select_plain_milp
from activelo_dist.core.se3 import euler_to_rotation, make_se3, se3_inverse, transform_points
from activelo_dist.core.selection import select_exact
from activelo_dist.data.catalog import make_catalog, sequence_row_from_disk, write_catalog
from activelo_dist.data.features_io import FeatureParams
from activelo_dist.data.kitti import write_scan, write_sequence_meta
from activelo_dist.errors import DataError, SelectionError
from activelo_dist.pipeline.features import (
    DRIVER_COLUMNS,
    FEATURES_SCHEMA,
    compute_features,
    compute_features_to_file,
    rewrite_features,
)
from activelo_dist.pipeline.itss import ItssResult, add_pool_scores, run_itss


def _path(corners, step):
    out = []
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, int(round(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * t / n for t in range(n))
    out.append(np.asarray(corners[-1], float))
    return np.asarray(out)


SHAPES = {
    "straight_fast": ([(0, 0, 0), (400, 0, 0)], 2.0),
    "l_slow": ([(0, 0, 0), (120, 0, 0), (120, 90, 0)], 0.6),
    "rect": ([(50, 0, 0), (100, 0, 0), (100, 60, 0), (0, 60, 0), (0, 0, 0), (50, 0, 0)], 1.0),
    "zigzag": ([(0, 0, 0), (80, 0, 0), (80, 50, 0), (200, 50, 0), (200, 0, 0), (260, 0, 0)], 1.3),
    "u_turn": ([(0, 0, 0), (150, 0, 0), (150, 30, 0), (0, 30, 0)], 0.9),
    "stair": ([(0, 0, 0), (60, 0, 0), (60, 60, 0), (120, 60, 0), (120, 120, 0)], 1.6),
}


def _write_pool(root, n_scans=3, clutter=None):
    rng = np.random.default_rng(0)
    k = 1500
    world = np.vstack([np.c_[rng.uniform(-20, 20, k), rng.uniform(-20, 20, k), np.full(k, -1.7)],
                       np.c_[np.full(k, 15.0), rng.uniform(-20, 20, k), rng.uniform(-1.7, 3, k)]])
    rows = []
    for sid, (corners, step) in SHAPES.items():
        P = _path(corners, step)
        d = np.diff(P, axis=0)
        yaw = np.r_[np.arctan2(d[:, 1], d[:, 0]), np.arctan2(d[-1, 1], d[-1, 0])]
        T = np.stack([make_se3(euler_to_rotation(np.array([0, 0, y])), p) for y, p in zip(yaw, P, strict=True)])
        write_sequence_meta(root, sid, T)
        extra = (clutter or {}).get(sid, 0)
        for f in range(n_scans):
            pts = transform_points(se3_inverse(T[f]), world + np.array([P[0][0], P[0][1], 0]))
            if extra:
                pts = np.vstack([pts, rng.uniform(-20, 20, (extra, 3))])
            write_scan(root, sid, f, np.c_[pts, np.ones(len(pts))].astype(np.float32))
        rows.append(sequence_row_from_disk(root, sid, domain="general"))
    return rows


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    root = tmp_path_factory.mktemp("pool")
    rows = _write_pool(root, clutter={"rect": 800, "zigzag": 300, "stair": 1500})
    # a snowy sequence (other domain) and a test sequence: never part of the ITSS pool
    write_sequence_meta(root, "snowy", np.tile(np.eye(4), (5, 1, 1)) @ make_se3(np.eye(3), np.zeros(3)))
    rows.append(sequence_row_from_disk(root, "snowy", domain="snowy"))
    rows.append({**rows[0], "sequence_id": "test_seq", "split": "test"})
    cat = root / "catalog.parquet"
    write_catalog(make_catalog(rows), cat)
    return root, cat


def _cfg(tmp_path, *extra):
    return load_config([], [f"storage.root={tmp_path / 'runs'}", "itss.n_intervals=2", *extra])


def test_local_features_cover_every_quantity(pool):
    from activelo_dist.data.catalog import read_catalog

    root, cat = pool
    table = compute_features(read_catalog(cat).slice(0, 6), FeatureParams(), use_ray=False)
    assert table.schema == FEATURES_SCHEMA
    d = table.to_pydict()
    assert d["sequence_id"] == list(SHAPES)
    i = d["sequence_id"].index("rect")
    assert d["n_inner_nodes"][i] == 4 and d["n_scan_pairs"][i] == 2
    assert d["n_inner_nodes"][d["sequence_id"].index("straight_fast")] == 0
    # clutter raises s_o; the clean straight sequence is near zero
    so = dict(zip(d["sequence_id"], d["s_o"], strict=True))
    assert so["straight_fast"] < 0.05 < so["rect"] and so["stair"] > so["rect"]
    assert set(d["param_outlier_eps_m"]) == {0.3}
    assert all(e == "" for e in d["error"])


@pytest.mark.ray
def test_ray_features_equal_local_features(pool, ray_local):
    from activelo_dist.data.catalog import read_catalog

    root, cat = pool
    catalog = read_catalog(cat).slice(0, 6)
    local = compute_features(catalog, FeatureParams(), use_ray=False)
    dist = compute_features(catalog, FeatureParams(), use_ray=True, concurrency=2)
    assert dist.num_rows == local.num_rows
    for name in ("sequence_id", "node_frames", "n_nodes", "theta_std", "v_mean", "length_m", "s_o", "n_outliers", "params_hash"):
        a, b = local.column(name).to_pylist(), dist.column(name).to_pylist()
        if isinstance(a[0], float):
            assert np.allclose(a, b), name
        else:
            assert a == b, name


@pytest.mark.ray
def test_features_streamed_into_the_file_equal_the_gathered_table(pool, ray_local, tmp_path):
    """The Ray job's blocks go into features.parquet as they arrive (one block a sequence here, so
    the order is tested): the file is the whole table in catalog order, the driver gets its columns."""
    from activelo_dist.data.catalog import read_catalog

    root, cat = pool
    catalog = read_catalog(cat).slice(0, 6)
    local = compute_features(catalog, FeatureParams(), use_ray=False)
    path = tmp_path / "f" / "features.parquet"
    narrow = compute_features_to_file(catalog, FeatureParams(), path, "key1", use_ray=True, concurrency=2, rows_per_block=1)
    assert narrow.column_names == DRIVER_COLUMNS and narrow.num_rows == 6
    on_disk = pq.read_table(path)
    assert on_disk.schema.metadata[b"activelo.features_key"] == b"key1"
    assert on_disk.column("row_index").to_pylist() == list(range(6))
    assert on_disk.column_names == FEATURES_SCHEMA.names
    for name in FEATURES_SCHEMA.names:
        if name.endswith("_seconds"):  # timings differ from run to run
            continue
        a, b = local.column(name).to_pylist(), on_disk.column(name).to_pylist()
        if isinstance(a[0], float):
            assert np.allclose(a, b, equal_nan=True), name
        else:
            assert a == b, name
    assert narrow.to_pydict() == on_disk.select(DRIVER_COLUMNS).to_pydict()
    assert [p.name for p in path.parent.iterdir()] == ["features.parquet"]  # no temporary left


def test_features_file_is_all_or_nothing_and_rewrites_check_their_rows(pool, tmp_path, monkeypatch):
    import activelo_dist.pipeline.features as features_mod
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.errors import ActiveLOError

    root, cat = pool
    catalog = read_catalog(cat).slice(0, 4)
    path = tmp_path / "features.parquet"
    real = features_mod._feature_parts

    def dies_after_one_block(*args, **kw):
        yield next(iter(real(*args, **kw)))
        raise OSError("worker lost")

    monkeypatch.setattr(features_mod, "_feature_parts", dies_after_one_block)
    with pytest.raises(OSError, match="worker lost"):
        compute_features_to_file(catalog, FeatureParams(), path, "k", use_ray=False)
    assert list(tmp_path.iterdir()) == []  # neither the file nor a partial one
    monkeypatch.setattr(features_mod, "_feature_parts", real)
    narrow = compute_features_to_file(catalog, FeatureParams(), path, "k", use_ray=False)
    rows = narrow.column("row_index").to_numpy()
    rewrite_features(path, "k", {"score": np.arange(4.0)}, rows, {"lambdas": [1, 2]})
    t = pq.read_table(path)
    assert t.column("score").to_pylist() == [0.0, 1.0, 2.0, 3.0] and t.num_rows == 4
    assert t.column("theta").to_pylist() == compute_features(catalog, FeatureParams(), use_ray=False).column("theta").to_pylist()
    assert json.loads(t.schema.metadata[b"activelo.lambdas"]) == [1, 2]
    with pytest.raises(ActiveLOError, match="not the rows"):
        rewrite_features(path, "k", {"score": np.zeros(4)}, rows[::-1].copy())
    assert pq.read_table(path).column("score").to_pylist() == [0.0, 1.0, 2.0, 3.0]  # untouched


@pytest.mark.ray
def test_ray_candidate_path_equals_the_exact_selection(ray_local):
    import pyarrow as pa
    import ray

    from activelo_dist.core.selection import equal_count_intervals
    from activelo_dist.pipeline.itss import select_distributed

    rng = np.random.default_rng(0)
    N = 20_000
    t = pa.table({
        "row_index": np.arange(N), "s_o": rng.random(N).round(3), "v_mean": rng.gamma(4, 2, N),
        "theta_std": rng.random(N), "l_std": rng.gamma(2, 50, N), "v_std": rng.random(N),
        "turn_speed_sum": rng.integers(0, 5, N).astype(float), "length_m": rng.gamma(3, 300, N),
    })
    ds = ray.data.from_arrow([t.slice(s, 2500) for s in range(0, N, 2500)])
    res, so_iv, v_iv = select_distributed(ds, 7, 3, (1, 1, 1, 1, 1), "robust")
    scored, _ = add_pool_scores(t, (1, 1, 1, 1, 1), "robust")
    c = scored.column("score").to_numpy()
    a = so_iv.labels(t.column("s_o").to_numpy())
    b = v_iv.labels(t.column("v_mean").to_numpy())
    assert so_iv.as_dict() == equal_count_intervals(t.column("s_o").to_numpy(), 3, "s_o").as_dict()
    ref = select_exact(c, a, b, 7, 3, 3)
    assert res.selected.tolist() == ref.selected.tolist()
    assert res.objective == pytest.approx(select_plain_milp(c, a, b, 7, 3, 3, time_limit_s=60).objective)


def test_run_itss_writes_json_caches_features_and_logs_to_mlflow(pool, tmp_path):
    root, cat = pool
    cfg = _cfg(tmp_path)
    out = tmp_path / "sel" / "selection.json"
    res = run_itss(cfg, cat, 3, out, use_ray=False)
    on_disk = json.loads(out.read_text())
    assert on_disk["selected"] == res.selected and len(res.selected) == 3
    assert {"selected", "objective", "status", "u", "intervals"} <= set(on_disk)
    assert on_disk["status"] == "optimal" and on_disk["u"] == 3
    assert ItssResult.from_json(on_disk) == res  # the typed result is the file, both ways
    assert res.to_json() == {k: v for k, v in on_disk.items() if k != "written_by"}  # + the writer mark
    with pytest.raises(DataError, match="not an ITSS selection"):
        ItssResult.from_json({"selected": []}, out)
    assert set(res.selected) <= set(SHAPES)  # never the snowy or the test sequence
    assert res.pool_size == 6
    # every interval covered
    assert {s["so_interval"] for s in res.sequences} == {0, 1}
    assert {s["v_interval"] for s in res.sequences} == {0, 1}
    feats = pq.read_table(res.features_path)
    for col in ("F_var", "F_impor", "score", "s_o", "v_mean", "theta_std", "selected", "param_window_m"):
        assert col in feats.column_names
    assert sorted(np.asarray(feats.column("sequence_id"))[feats.column("selected").to_numpy(zero_copy_only=False)]) == sorted(res.selected)
    # the objective is the plain MILP's on the same table
    c = feats.column("score").to_numpy()
    a, b = feats.column("so_interval").to_numpy(), feats.column("v_interval").to_numpy()
    assert res.objective == pytest.approx(select_plain_milp(c, a, b, 3).objective)
    # MLflow: a run named itss with the params, metrics and both artifacts
    import mlflow

    mlflow.set_tracking_uri(cfg.mlflow_uri())
    runs = mlflow.search_runs(experiment_names=[cfg.tracking.experiment], output_format="list")
    assert [r.info.run_name for r in runs] == ["itss"]
    run = runs[0]
    assert run.data.params["itss.u_requested"] == "3" and run.data.metrics["objective"] == pytest.approx(res.objective)
    arts = {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id)}
    assert {"selection.json", "features.parquet"} <= arts
    # second call reuses the cache; a parameter change recomputes
    cfg2 = _cfg(tmp_path, "tracking.enabled=false")
    assert run_itss(cfg2, cat, 3, out, use_ray=False).features_reused is True
    cfg3 = _cfg(tmp_path, "tracking.enabled=false", "itss.window_m=30")
    assert run_itss(cfg3, cat, 3, out, use_ray=False).features_reused is False


def test_run_itss_quarantines_sequences_without_scans_and_strict_fails(pool, tmp_path):
    root, cat = pool
    from activelo_dist.data.catalog import read_catalog

    table = read_catalog(cat)
    rows = table.to_pylist()
    # a general-domain pool sequence with poses but a single scan: no pair, s_o undefined
    write_sequence_meta(root, "one_scan", np.stack([make_se3(np.eye(3), np.array([i * 1.0, 0, 0])) for i in range(50)]))
    write_scan(root, "one_scan", 0, np.ones((10, 4), np.float32))
    rows.append(sequence_row_from_disk(root, "one_scan"))
    cat2 = tmp_path / "cat2.parquet"
    write_catalog(make_catalog(rows), cat2)
    res = run_itss(_cfg(tmp_path, "tracking.enabled=false"), cat2, 2, tmp_path / "s.json", use_ray=False)
    assert [e["sequence_id"] for e in res.excluded] == ["one_scan"] and "s_o" in res.excluded[0]["reason"]
    assert "one_scan" not in res.selected
    with pytest.raises(DataError, match="one_scan"):
        run_itss(_cfg(tmp_path, "tracking.enabled=false", "data.strict=true"), cat2, 2, tmp_path / "s2.json", use_ray=False)


def test_run_itss_errors_and_budget(pool, tmp_path):
    root, cat = pool
    cfg = _cfg(tmp_path, "tracking.enabled=false")
    with pytest.raises(SelectionError, match="larger than the pool"):
        run_itss(cfg, cat, 7, tmp_path / "a.json", use_ray=False)
    with pytest.raises(SelectionError, match="itss.domain"):
        run_itss(_cfg(tmp_path, "tracking.enabled=false", "itss.domain=desert"), cat, 2, tmp_path / "b.json", use_ray=False)
    res = run_itss(_cfg(tmp_path, "tracking.enabled=false", "itss.budget_kind=metres", "itss.budget=900"), cat, None,
                   tmp_path / "c.json", use_ray=False)
    feats = pq.read_table(res.features_path).to_pydict()
    length = dict(zip(feats["sequence_id"], feats["length_m"], strict=True))
    assert sum(length[s] for s in res.selected) <= 900 + 1e-6
    assert res.method == "knapsack" and res.gap is not None and res.gap <= 1e-3


def test_cli_itss(pool, tmp_path):
    from typer.testing import CliRunner

    from activelo_dist.cli import app

    root, cat = pool
    out = tmp_path / "cli" / "sel.json"
    r = CliRunner().invoke(app, ["itss", "--catalog", str(cat), "--u", "2", "--out", str(out), "--local",
                                 "--set", f"storage.root={tmp_path / 'runs'}", "--set", "tracking.enabled=false"])
    assert r.exit_code == 0, r.output
    assert "selected" in r.output and len(json.loads(out.read_text())["selected"]) == 2
    r = CliRunner().invoke(app, ["itss", "--catalog", str(cat), "--u", "99", "--out", str(out), "--local",
                                 "--set", f"storage.root={tmp_path / 'runs'}", "--set", "tracking.enabled=false"])
    assert r.exit_code != 0 and isinstance(r.exception, SelectionError)
