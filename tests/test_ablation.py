"""actors/ablation.py: every row is a real evaluation of one pipeline; the table says which is which."""

from __future__ import annotations

import dataclasses

import pytest

from actors.ablation import (
    ROWS, AblationConfig, _candidates, _check_pipeline, _reward, constant_velocity, exposure_features, paper_prices, run, summary
)  # fmt: skip
from common.checkpoint import save_checkpoint
from common.config import ConfigError, EnvConfig, ModelConfig, paper_env
from common.features import feature_names
from common.model import DTQN, model_to_dict
from common.pipeline import pipeline_record


def test_rows_change_one_thing_each_against_their_anchor():
    envs = {name: make(EnvConfig()) for name, _, make, _ in ROWS}
    paper, default = envs["paper"], envs["default"]
    assert default == EnvConfig()
    # The rows whose networks were trained before the default's prices moved build on the previous default.
    prices = envs["default-prices"]
    assert prices == _reward(default, w_exposed=2.0, w_collision=5.0) and prices.reward.shaping == "goal"
    assert (paper.reward.w_exposed, paper.reward.w_collision) == (2.0, 5.0), "the paper keeps its prices"
    assert (paper.tracker, paper.candidates.generator, paper.candidates.decision_steps) == ("pf", "paper", 20)
    assert envs["paper+hiding"].tracker == "hiding" and envs["paper+hiding"].candidates == paper.candidates
    assert envs["paper+cover"].candidates.generator == "cover" and envs["paper+cover"].tracker == "pf"
    assert envs["paper+H8"].candidates.decision_steps == 8 and envs["paper+H8"].tracker == "pf"
    assert envs["default-pf"].tracker == "pf" and envs["default-pf"].candidates == default.candidates
    assert envs["default-H20"].candidates.decision_steps == 20
    assert envs["default+cover"] == _candidates(prices, generator="cover", max_candidates=15)
    assert envs["default+wait"] == _candidates(prices, wait=True)
    assert envs["default+exposed6"] == _reward(default, w_exposed=6.0, w_collision=15.0)
    assert envs["default+3step"] == envs["default+target2000"] == prices  # training options: same pipeline
    exposure = envs["default-exposure"]
    assert (default.candidates.features, exposure.candidates.features) == ("imagined", "exposure")
    assert _candidates(exposure, features="imagined") == prices, "only the feature schema differs"
    lookahead = envs["default-imagined"]
    assert lookahead.candidates.features == "lookahead" and _candidates(lookahead, features="imagined") == prices
    drift = envs["default-exposure+drift-features"]
    assert drift.candidates.feature_heading_spread == drift.hiding.heading_spread == (-1.0, 0.0, 1.0)
    assert _candidates(drift, feature_heading_spread=()) == exposure, "only the features' prediction differs"
    cv = envs["default-cv"]
    assert (cv.hiding.heading_spread, cv.hiding.w_exposure) == ((), 12.0) and default.hiding.heading_spread
    assert dataclasses.replace(cv, hiding=default.hiding) == exposure, "only the tracker's prediction differs"
    assert envs["default-cv-H20"] == _candidates(cv, decision_steps=20)
    assert envs["default-cv+cover"].candidates.generator == "cover" and envs["default-cv+cover"].hiding == cv.hiding
    assert envs["default-cv+exposed6"].reward.w_exposed == 6.0 and envs["default-cv+exposed6"].hiding == cv.hiding
    assert envs["default-cv+3step"] == envs["default-cv+dqfd"] == cv  # training options: same pipeline, other networks


def test_a_checkpoint_recorded_before_heading_hypotheses_belongs_to_the_constant_velocity_rows(tmp_path):
    record = pipeline_record(exposure_features(paper_prices(EnvConfig())))
    record["hiding"] = {k: v for k, v in record["hiding"].items() if k != "heading_spread"} | {"w_exposure": 12.0}
    old = tmp_path / "old.pt"
    save_checkpoint(old, {"dqn": {}, "pipeline": record})
    _check_pipeline("default-cv", str(old), constant_velocity(paper_prices(EnvConfig())))
    with pytest.raises(ConfigError, match="another pipeline"):
        _check_pipeline("default", str(old), EnvConfig())


def test_a_tiny_ablation_runs_real_evaluations_and_tabulates_them(tmp_path):
    rows = ("paper", "default", "default-exposure")
    cfg = AblationConfig(out=str(tmp_path), maps=(0, 1), episodes=1, rows=rows, workers=1, oracle_lookahead=4)
    results = run(cfg)
    assert [name for name, _, _ in results] == list(rows)
    for name, _, by_method in results:
        assert set(by_method) == {"goal", "oracle"}
    assert (tmp_path / "default" / "episodes-oracle.csv").exists()
    # Neither goal nor the oracle reads the features: the two schemas' rows share one measurement.
    assert not (tmp_path / "default-exposure").exists() and results[1][2] == results[2][2]
    table = summary(cfg, results)
    assert "| paper |" in table and "| default |" in table and "uses the simulator" in table
    with pytest.raises(ConfigError, match="unknown ablation rows"):
        run(AblationConfig(out=str(tmp_path), rows=("nope",)))
    with pytest.raises(ConfigError, match="checkpoint"):
        run(AblationConfig(out=str(tmp_path), checkpoint=("lstm=x.pt",)))


def untrained_checkpoint(path, env: EnvConfig):
    """A real DTQN checkpoint (untrained weights) recording the pipeline `env`."""
    schema = env.candidates.features
    model_cfg = ModelConfig(features=schema, n_features=len(feature_names(schema)))
    state = {"dqn": {"model": model_to_dict(model_cfg), "online": DTQN(model_cfg).state_dict()}, "pipeline": pipeline_record(env)}
    save_checkpoint(path, state)
    return str(path)


def test_a_checkpoint_of_another_pipeline_is_refused_before_anything_runs(tmp_path):
    paper = untrained_checkpoint(tmp_path / "paper.pt", paper_env(EnvConfig()))
    with pytest.raises(ConfigError, match="another pipeline"):
        run(AblationConfig(out=str(tmp_path / "out"), checkpoint=(f"default={paper}",)))
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="not a readable checkpoint|no checkpoint"):
        run(AblationConfig(out=str(tmp_path / "out"), checkpoint=(f"default={tmp_path / 'missing.pt'}",)))


def test_a_paper_checkpoint_is_its_rows_whatever_hiding_tracker_and_prediction_settings_it_recorded(tmp_path):
    record = pipeline_record(paper_env(EnvConfig()))
    record["hiding"] = {**record["hiding"], "w_exposure": 12.0, "heading_spread": []}  # unused under the field
    record["candidates"] = {**record["candidates"], "feature_heading_spread": [-1.0, 0.0, 1.0]}  # unused by its features
    paper = tmp_path / "paper.pt"
    save_checkpoint(paper, {"dqn": {}, "pipeline": record})
    _check_pipeline("paper", str(paper), paper_env(EnvConfig()))


def test_rows_that_differ_only_in_what_goal_and_the_oracle_do_not_read_share_them(tmp_path, monkeypatch):
    # The twin's features predict along heading hypotheses: goal and the oracle do not read features.
    drift = lambda e: _candidates(e, feature_heading_spread=(-1.0, 0.0, 1.0))  # noqa: E731
    ckpt = untrained_checkpoint(tmp_path / "drift.pt", drift(EnvConfig()))
    twin = ("twin", "the default with other features, another network", drift, "haven")
    monkeypatch.setattr("actors.ablation.ROWS", (*ROWS, twin))
    cfg = AblationConfig(
        out=str(tmp_path), maps=(0, 1), episodes=1, rows=("default", "twin"), workers=1, oracle_lookahead=4,
        checkpoint=(f"twin={ckpt}",),
    )  # fmt: skip
    (_, _, default), (_, _, twin_row) = run(cfg)
    assert set(default) == {"goal", "oracle"} and set(twin_row) == {"goal", "oracle", "haven"}
    assert twin_row["oracle"] is default["oracle"]  # measured once
    assert not (tmp_path / "twin" / "episodes-oracle.csv").exists()
    assert (tmp_path / "twin" / "episodes-haven.csv").exists()
