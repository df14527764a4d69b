import pytest
import yaml

from activelo_dist.config import Config, load_config, write_config
from activelo_dist.errors import ConfigError


def test_defaults_and_yaml_sets_only_what_differs(tmp_path):
    p = tmp_path / "a.yaml"
    p.write_text("train:\n  lr: 0.01\nais:\n  h: 3\n")
    cfg = load_config([p])
    assert cfg.train.lr == 0.01 and cfg.ais.h == 3
    assert cfg.train.batch_size == Config().train.batch_size


def test_unknown_key_rejected_with_path(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("train:\n  lr: 0.01\n  learning_rate: 3\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: unknown key 'train\.learning_rate'"):
        load_config([p])
    p.write_text("nosuchsection:\n  a: 1\n")
    with pytest.raises(ConfigError, match="unknown key 'nosuchsection'"):
        load_config([p])


def test_a_baseline_setting_of_the_old_evaluation_section_says_where_it_went(tmp_path):
    p = tmp_path / "old.yaml"
    p.write_text("evaluation:\n  baselines: [kiss-icp]\n  icp_voxel_m: 0.5\n  baseline_max_range_m: 50\n")
    with pytest.raises(ConfigError) as err:
        load_config([p])
    msg = str(err.value)
    assert "unknown key 'evaluation.baselines' (now 'baselines.methods')" in msg
    assert "unknown key 'evaluation.icp_voxel_m' (now 'baselines.icp_voxel_m')" in msg
    assert "unknown key 'evaluation.baseline_max_range_m' (now 'baselines.max_range_m')" in msg
    p.write_text("baselines:\n  methods: [kiss-icp]\n  icp_voxel_m: 0.5\n  max_range_m: 50\n")
    cfg = load_config([p])
    assert cfg.baselines.methods == ["kiss-icp"] and cfg.baselines.icp_voxel_m == 0.5 and cfg.baselines.max_range_m == 50


def test_a_removed_setting_is_named_with_the_reason(tmp_path):
    p = tmp_path / "old.yaml"  # as a resolved config.yaml of an older run has them
    p.write_text("strategy:\n  max_budget_fraction: 1.0\nray:\n  node_ip_address: 127.0.0.1\n"
                 "  include_dashboard: false\n")
    with pytest.raises(ConfigError) as err:
        load_config([p])
    msg = str(err.value)
    assert "unknown key 'strategy.max_budget_fraction' (removed: a run selects until" in msg
    assert "unknown key 'ray.node_ip_address' (removed: a local cluster is always on 127.0.0.1)" in msg
    assert "unknown key 'ray.include_dashboard' (removed: a local cluster runs without a dashboard)" in msg


def test_wrong_type_names_key(tmp_path):
    with pytest.raises(ConfigError, match=r"'ais\.h'"):
        load_config(None, ["ais.h=many"])
    with pytest.raises(ConfigError, match=r"'train\.lr'"):
        load_config(None, ["train.lr=-1"])


def test_overrides_win_and_parse_yaml_values(tmp_path):
    p = tmp_path / "a.yaml"
    p.write_text("strategy:\n  names: [activelo]\n")
    cfg = load_config([p], ["strategy.names=[random, full]", "train.use_gpu=true", "ais.aug_scale=0.25"])
    assert cfg.strategy.names == ["random", "full"]
    assert cfg.train.use_gpu is True and cfg.ais.aug_scale == 0.25
    with pytest.raises(ConfigError, match="section.key=value"):
        load_config(None, ["train.lr"])
    with pytest.raises(ConfigError, match="unknown key 'train.nope'"):
        load_config(None, ["train.nope=1"])


def test_resolved_config_round_trips(tmp_path):
    cfg = load_config(None, ["itss.u=4"])
    out = write_config(cfg, tmp_path / "resolved.yaml")
    data = yaml.safe_load(out.read_text())
    assert data["itss"]["u"] == 4 and "storage" in data and "ray" in data
    assert load_config([out]) == cfg


def test_every_shipped_config_loads():
    from pathlib import Path

    configs = sorted((Path(__file__).parents[1] / "configs").glob("*.yaml"))
    assert configs, "configs/ has no YAML files"
    for c in configs:
        load_config([c])


def test_mlflow_uri_default_is_sqlite_under_root(tmp_path, monkeypatch):
    monkeypatch.delenv("ACTIVELO_MLFLOW_URI", raising=False)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    cfg = load_config(None, [f"storage.root={tmp_path}"])
    assert cfg.mlflow_uri() == f"sqlite:///{tmp_path}/mlflow.db"
    monkeypatch.setenv("ACTIVELO_MLFLOW_URI", "http://127.0.0.1:5000")
    assert cfg.mlflow_uri() == "http://127.0.0.1:5000"
