"""Defaults live in one place: every plain parameter dataclass built from the default config
sections equals the dataclass's own defaults (core and model code keep dataclasses so they need
no pydantic tree; this test keeps the two from drifting apart)."""

from dataclasses import asdict, fields

import pytest

from activelo_dist.config import Config


@pytest.fixture(scope="module")
def cfg():
    return Config()


def test_net_params_match_the_model_section(cfg):
    from activelo_dist.model.net import NetParams, model_params

    assert asdict(model_params(cfg.model)) == asdict(NetParams())
    # every NetParams field is settable from the config (nothing only reachable in code)
    assert {f.name for f in fields(NetParams)} <= set(cfg.model.model_dump())


def test_loss_params_match_the_train_section(cfg):
    from activelo_dist.model.loss import LossParams, loss_params

    assert asdict(loss_params(cfg.train)) == asdict(LossParams())
    assert {f.name for f in fields(LossParams)} <= set(cfg.train.model_dump())


def test_preprocess_params_match_the_preprocessing_section(cfg):
    from activelo_dist.data.preprocess import PreprocessParams, preprocess_params

    assert preprocess_params(cfg.preprocessing) == PreprocessParams()
    assert {f.name for f in fields(PreprocessParams)} <= set(cfg.preprocessing.model_dump())


def test_feature_and_trajectory_params_match_the_itss_and_data_sections(cfg):
    from activelo_dist.core.trajectory import TrajectoryParams
    from activelo_dist.data.features_io import FeatureParams, feature_params_from_config

    fp = feature_params_from_config(cfg.itss, cfg.data)
    assert fp == FeatureParams()
    assert fp.trajectory() == TrajectoryParams()
