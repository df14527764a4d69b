"""The driver's typed run state: step keys and selection entries round-trip through state.json."""

import json

import pytest

from activelo_dist.pipeline.state import RunState, SelectionEntry, Step, load_state, save_state


def test_step_keys():
    assert Step.INIT.at() == "init"
    assert [s.at(3) for s in (Step.TRAIN, Step.EVAL, Step.SCORE, Step.SELECT)] == \
        ["train:3", "eval:3", "score:3", "select:3"]
    with pytest.raises(ValueError, match="needs a round"):
        Step.TRAIN.at()


def test_state_round_trips_with_typed_entries(tmp_path):
    st = RunState("activelo", 1, "activelo-s1")
    st.selected = [SelectionEntry("kitti00", 0, "itss", 0.25), SelectionEntry("snow003", 1, "activelo top-1 of 9", None)]
    st.steps_done = [Step.INIT.at(), Step.TRAIN.at(0)]
    path = save_state(st, tmp_path / "state.json") or tmp_path / "state.json"
    raw = json.loads(path.read_text())
    # the file keeps the plain layout readers (jobs, tests, users) rely on
    assert raw["selected"][0] == {"sequence_id": "kitti00", "round": 0, "reason": "itss", "score": 0.25}
    assert raw["steps_done"] == ["init", "train:0"]
    back = load_state(path)
    assert back == st and isinstance(back.selected[1], SelectionEntry)
    assert back.selected_ids() == ["kitti00", "snow003"] and back.done("train:0") and not back.done("eval:0")
