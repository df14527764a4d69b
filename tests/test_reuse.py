"""The reuse store: entries are found exactly under the key that made them, say whose they are,
and keep the names older storage roots hold (so those resume and reuse)."""

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from activelo_dist.pipeline.reuse import (
    Hit,
    ReuseStore,
    evaluation_key,
    reuse_line,
    reuse_summary,
    scores_key,
    training_key,
)

CFG = {"model": {"a": 1}, "train": {"lr": 1e-3}, "preprocessing": {"n": 256}, "evaluation": {"split": "test"},
       "ais": {"h": 1}}


def test_keys_are_the_digests_older_storage_roots_hold():
    # the digests of the formulas the single driver module used (entries written before the store)
    assert training_key([["a", "b"]], [1], 0, False, CFG, Path("/p/catalog.parquet")) == "ef7cada4c98f8b90"
    assert evaluation_key(CFG, Path("/p/catalog.parquet")) == "32aa568072"
    ids = pa.array(["c", "a", "b"])
    assert scores_key("ef7cada4c98f8b90", 0, 0, CFG, False, ids) == "63d4cba9a8ca7661"


def test_keys_change_with_what_determines_the_work():
    base = training_key([["a", "b"]], [1], 0, False, CFG, Path("/p/c.parquet"))
    assert training_key([["a", "c"]], [1], 0, False, CFG, Path("/p/c.parquet")) != base
    assert training_key([["a", "b"]], [2], 0, False, CFG, Path("/p/c.parquet")) != base
    assert training_key([["a", "b"]], [1], 1, False, CFG, Path("/p/c.parquet")) != base
    ids = pa.array(["c", "a", "b"])
    k = scores_key(base, 0, 0, CFG, False, ids)
    assert scores_key(base, 0, 0, CFG, False, pa.array(["b", "c", "a"])) == k  # the pool's order does not count
    assert scores_key(base, 1, 0, CFG, False, ids) != k  # another seed: other AIS augmentations
    assert scores_key(base, 0, 0, CFG, True, ids) != k  # the oracle's table is not AIS's
    assert scores_key(base, 0, 0, CFG, True, ids, gain=True) not in (k, scores_key(base, 0, 0, CFG, True, ids))  # nor the gain oracle's
    gain = scores_key(base, 0, 0, CFG, True, ids, gain=True)
    assert scores_key(base, 0, 0, CFG, True, ids, gain="pooled") == gain  # the tables computed before the name
    assert scores_key(base, 0, 0, CFG, True, ids, gain="log_sequence") not in (gain, k)  # another val objective


def test_store_finds_what_it_keeps_and_who_computed_it(tmp_path):
    store = ReuseStore(tmp_path, enabled=True)
    assert store.find("training", "k1") is None
    store.put_json("training", "k1", {"loss": 0.5}, ("activelo-s0", "activelo", 0))
    hit = store.find("training", "k1")
    assert hit.path == tmp_path / "shared_training" / "k1.json" and json.loads(hit.path.read_text()) == {"loss": 0.5}
    assert (hit.producer, hit.producer_round, hit.producer_strategy) == ("activelo-s0", 0, "activelo")
    assert store.find("training", "k2") is None

    src = tmp_path / "eval_round00"
    src.mkdir()
    (src / "evaluation.json").write_text("{}")
    store.put_folder("evaluation", "k1-e", src, {"avg": {"t_rel": 1.0}}, ("activelo-s0", "activelo", 0))
    hit = store.find("evaluation", "k1-e")
    assert hit.path.name == "eval-k1-e" and (hit.path / "evaluation.json").is_file()
    assert json.loads((hit.path / "done.json").read_text()) == {"avg": {"t_rel": 1.0}}

    table = pa.table({"sequence_id": ["a"], "n_pairs": [2]})
    store.put_file("scores", "s1", lambda p: pq.write_table(table, p), ("srl-s0", "srl", 1))
    hit = store.find("scores", "s1")
    assert hit.path.name == "scores-s1.parquet" and pq.read_table(hit.path).equals(table)
    assert hit.producer == "srl-s0" and hit.producer_round == 1


def test_an_evaluation_counts_only_once_its_result_is_written(tmp_path):
    (tmp_path / "shared_training" / "eval-k-e").mkdir(parents=True)  # a copy cut short
    assert ReuseStore(tmp_path, enabled=True).find("evaluation", "k-e") is None


def test_a_disabled_store_keeps_and_finds_nothing(tmp_path):
    store = ReuseStore(tmp_path, enabled=False)
    store.put_json("training", "k1", {"loss": 0.5}, ("activelo-s0", "activelo", 0))
    assert not (tmp_path / "shared_training").exists()
    (tmp_path / "shared_training").mkdir()
    (tmp_path / "shared_training" / "k1.json").write_text("{}")
    assert store.find("training", "k1") is None


def test_an_entry_of_an_older_root_has_no_producer_and_is_still_found(tmp_path):
    (tmp_path / "shared_training").mkdir()
    (tmp_path / "shared_training" / "k1.json").write_text("{}")
    hit = ReuseStore(tmp_path, enabled=True).find("training", "k1")
    assert hit is not None and hit.producer == ""
    assert "from an earlier run (shared_training/k1.json)" in reuse_line(0, ["training"], hit, "srl")


def test_the_line_says_when_a_run_becomes_another_strategys_run():
    hit = Hit(Path("/r/shared_training/k.json"), "activelo-s0", 1, "activelo")
    line = reuse_line(1, ["training"], hit, "srl")
    assert line.startswith("round 1: reused training from activelo-s0 round 1 (shared_training/k.json)")
    assert "selections through round 1 equal activelo-s0's" in line
    # round 0 (the shared ITSS start) and the same strategy are the expected sharing: no such clause
    assert "equal" not in reuse_line(0, ["training"], Hit(hit.path, "activelo-s0", 0, "activelo"), "srl")
    assert "equal" not in reuse_line(1, ["scores"], hit, "srl")


def test_the_run_summary_line_groups_reuse_by_source():
    rounds = [{"round": 0, "reused": {"train": "activelo-s0", "evaluate": "activelo-s0", "score": "activelo-s0"}},
              {"round": 1}]
    assert reuse_summary(rounds) == "reused round 0 train, evaluate, score from activelo-s0"
    assert reuse_summary([{"round": 0}]) == ""
