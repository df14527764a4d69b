"""The report options of the command line: `data inspect --stats`, `data synth --only` and
`compare --by-scene`, on real files (the synthetic `tiny` pool, evaluation JSONs in the format
`activelo evaluate` writes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from typer.testing import CliRunner

from activelo_dist.cli import app
from activelo_dist.data.catalog import read_catalog
from activelo_dist.errors import ConfigError, DataError


def test_inspect_stats_gives_per_group_figures_of_the_catalog(tiny_pool):
    res = CliRunner().invoke(app, ["data", "inspect", str(tiny_pool), "--stats"])
    assert res.exit_code == 0, res.output
    lines = res.output.strip().splitlines()
    figures = json.loads(lines[-1])
    table = read_catalog(tiny_pool).to_pylist()
    for key, rows in (("pool_general", [r for r in table if r["split"] == "pool" and r["domain"] == "general"]),
                      ("pool_snowy", [r for r in table if r["split"] == "pool" and r["domain"] == "snowy"]),
                      ("test_snowy_2", [r for r in table if r["split"] == "test" and r["group"] == "snowy_2"])):
        assert rows, key
        assert figures[f"{key}_n"] == len(rows)
        assert figures[f"{key}_snow_pct"] == round(100 * float(np.mean([r["snow_fraction"] for r in rows])), 2)
        on_disk = sum(f.stat().st_size for r in rows
                      for f in (Path(r["root"]) / "sequences" / r["sequence_id"]).rglob("*") if f.is_file())
        assert figures[f"{key}_bytes"] == on_disk > 0
    assert figures["pool_general_snow_pct"] == 0.0 < figures["pool_snowy_snow_pct"]  # clear drives have no snow
    # the markdown table: a header and one row per group, naming the scene types
    rows = [ln for ln in lines if ln.startswith("| test snowy_2 |") or ln.startswith("| pool snowy |")]
    assert len(rows) == 2 and "open" in rows[0] + rows[1]


def test_synth_only_generates_the_named_sequences_as_the_whole_preset_does(tiny_pool, tmp_path):
    out = tmp_path / "p"
    res = CliRunner().invoke(app, ["data", "synth", "--preset", "tiny", "--out", str(out), "--no-ray",
                                   "--only", "test_dyn0", "--only", "snow001"])
    assert res.exit_code == 0, res.output
    ids = sorted(pq.read_table(out / "catalog.parquet").column("sequence_id").to_pylist())
    assert ids == ["snow001", "test_dyn0"]
    assert sorted(p.name for p in (out / "sequences").iterdir()) == ids
    assert json.loads((out / "synth_preset.json").read_text())["sequences"] == ["snow001", "test_dyn0"]
    for sid in ids:  # the same scans as in the full pool of the same seed
        mine = sorted((out / "sequences" / sid / "velodyne").glob("*.bin"))
        full = sorted((tiny_pool.parent / "sequences" / sid / "velodyne").glob("*.bin"))
        assert [p.name for p in mine] == [p.name for p in full] and mine
        assert all(a.read_bytes() == b.read_bytes() for a, b in zip(mine, full, strict=True))


def test_synth_only_names_a_name_that_is_neither_split_nor_sequence(tmp_path):
    res = CliRunner().invoke(app, ["data", "synth", "--preset", "tiny", "--out", str(tmp_path / "p"), "--no-ray",
                                   "--only", "test", "--only", "nosuch"])
    # the known error `activelo` prints as one line and exit 1 (cli.main; tests/test_hardening.py)
    assert res.exit_code != 0 and isinstance(res.exception, ConfigError), res.output
    line = str(res.exception)
    assert "--only nosuch" in line and "pool, test, val" in line and "tiny" in line and "test_dyn0" in line
    assert not (tmp_path / "p" / "catalog.parquet").exists() and not (tmp_path / "p" / "sequences").exists()


def _evaluation(method: str, t_rel: dict[str, float], catalog: Path, segments: dict[str, int]) -> dict:
    """An evaluation JSON with the keys `activelo evaluate` writes (pipeline/evaluate.assemble_result)."""
    table = {r["sequence_id"]: r for r in read_catalog(catalog).to_pylist()}
    seqs = {sid: {"sequence_id": sid, "group": table[sid]["group"], "weather": table[sid]["weather"],
                  "t_rel": t, "r_rel": t / 10, "n_segments": segments[sid], "error": None} for sid, t in t_rel.items()}
    groups = {table[sid]["group"]: {"t_rel": t, "r_rel": t / 10} for sid, t in t_rel.items()}
    avg = float(np.mean(list(t_rel.values())))
    return {"method": method, "catalog": str(catalog), "split": "test", "sequences": seqs, "groups": groups,
            "avg": {"t_rel": avg, "r_rel": avg / 10}}


def test_compare_by_scene_splits_results_by_scene_and_marks_the_best(tiny_pool, tmp_path):
    # tiny's test split: test_dyn0 urban clear, test_s1_0 urban snow, test_s2_0 open snow
    scenes = {r["sequence_id"]: (r["scene"], r["weather"]) for r in read_catalog(tiny_pool).to_pylist()
              if r["split"] == "test"}
    assert scenes == {"test_dyn0": ("urban", "clear"), "test_s1_0": ("urban", "snow"), "test_s2_0": ("open", "snow")}
    segs = {"test_dyn0": 3, "test_s1_0": 1, "test_s2_0": 2}
    a = _evaluation("icp", {"test_dyn0": 2.0, "test_s1_0": 4.0, "test_s2_0": 30.0}, tiny_pool, segs)
    b = _evaluation("net", {"test_dyn0": 3.0, "test_s1_0": 1.0, "test_s2_0": 12.0}, tiny_pool, segs)
    paths = []
    for r in (a, b):
        p = tmp_path / f"{r['method']}.json"
        p.write_text(json.dumps(r))
        paths += ["--results", str(p)]
    res = CliRunner().invoke(app, ["compare", "--by-scene", *paths, "--out", str(tmp_path / "cmp")])
    assert res.exit_code == 0, res.output
    cells = json.loads(res.output.strip().splitlines()[-1])
    assert cells["icp"]["snowy_2"] == 30.0 and cells["net"]["Avg"] == (3.0 + 1.0 + 12.0) / 3
    assert cells["icp"]["urban+suburban, clear"] == 2.0 and cells["net"]["open, snow"] == 12.0
    assert cells["best_above_10pct"] == {"dynamic": "0/1", "snowy_1": "0/1", "snowy_2": "1/1", "all": "1/3"}
    assert cells["best_median"] == {"dynamic": 2.0, "snowy_1": 1.0, "snowy_2": 12.0}
    md = (tmp_path / "cmp" / "by_scene.md").read_text()
    assert "| test_s2_0 | snowy_2 | open | " in md and "| 30.00 | **12.00** |" in md
    saved = json.loads((tmp_path / "cmp" / "by_scene.json").read_text())
    assert saved["written_by"] == "activelo compare" and saved["net"] == cells["net"]


def test_compare_by_scene_weights_sequences_by_their_segments(tiny_pool, tmp_path):
    """Two snowy urban sequences of 1 and 3 segments: the kind's value is (1·a + 3·b) / 4."""
    from activelo_dist.pipeline.by_scene import by_scene, scene_table

    scenes = scene_table(tiny_pool)
    scenes["test_s2_0"] = {**scenes["test_s2_0"], "scene": "urban"}  # both snowy urban now
    r = _evaluation("m", {"test_s1_0": 2.0, "test_s2_0": 6.0}, tiny_pool, {"test_s1_0": 1, "test_s2_0": 3})
    _text, cells = by_scene([{**r, "_path": "m.json"}], scenes)
    assert cells["m"]["urban+suburban, snow"] == (1 * 2.0 + 3 * 6.0) / 4


def test_compare_by_scene_refuses_a_catalog_without_scenes(tmp_path, tiny_pool):
    table = read_catalog(tiny_pool)
    plain = tmp_path / "plain.parquet"
    pq.write_table(table.drop_columns(["scene"]), plain)
    r = _evaluation("m", {"test_s1_0": 2.0}, tiny_pool, {"test_s1_0": 1})
    (tmp_path / "m.json").write_text(json.dumps(r))
    res = CliRunner().invoke(app, ["compare", "--by-scene", "--results", str(tmp_path / "m.json"), "--catalog",
                                   str(plain), "--out", str(tmp_path / "cmp")])
    assert res.exit_code != 0 and isinstance(res.exception, DataError), res.output
    assert str(plain) in str(res.exception) and "scene" in str(res.exception)
    assert not (tmp_path / "cmp" / "by_scene.md").exists()


def test_compare_by_scene_defaults_to_the_baselines_and_each_runs_last_evaluation(tmp_path):
    from activelo_dist.pipeline.by_scene import default_inputs

    runs, base = tmp_path / "exp", tmp_path / "exp" / "baselines"
    for d in (runs / "activelo-s0" / "eval_round00", runs / "activelo-s0" / "eval_round02", runs / "notarun", base):
        d.mkdir(parents=True)
    (runs / "activelo-s0" / "state.json").write_text("{}")
    for d in (runs / "activelo-s0" / "eval_round00", runs / "activelo-s0" / "eval_round02"):
        (d / "evaluation.json").write_text(json.dumps({"method": "ckpt", "groups": {}, "avg": {}, "sequences": {}}))
    (base / "kiss-icp.json").write_text(json.dumps({"method": "kiss-icp", "groups": {}, "avg": {}, "sequences": {}}))
    (base / "by_scene.json").write_text(json.dumps({"written_by": "activelo compare"}))  # not an evaluation
    assert default_inputs(runs, base) == [(base / "kiss-icp.json", None),
                                          (runs / "activelo-s0" / "eval_round02" / "evaluation.json", "activelo-s0")]
