"""actors/ablation.py: every row is a real evaluation of one pipeline; the table says which is which."""

from __future__ import annotations

import pytest

from actors.ablation import ROWS, AblationConfig, run, summary
from common.config import ConfigError, EnvConfig


def test_rows_change_one_thing_each_against_their_anchor():
    envs = {name: make(EnvConfig()) for name, _, make, _ in ROWS}
    paper, default = envs["paper"], envs["default"]
    assert default == EnvConfig()
    assert (paper.tracker, paper.candidates.generator, paper.candidates.decision_steps) == ("pf", "paper", 20)
    assert envs["paper+hiding"].tracker == "hiding" and envs["paper+hiding"].candidates == paper.candidates
    assert envs["paper+cover"].candidates.generator == "cover" and envs["paper+cover"].tracker == "pf"
    assert envs["paper+H8"].candidates.decision_steps == 8 and envs["paper+H8"].tracker == "pf"
    assert envs["default-pf"].tracker == "pf" and envs["default-pf"].candidates == default.candidates
    assert envs["default-paper-candidates"].candidates.generator == "paper"
    assert envs["default-H20"].candidates.decision_steps == 20


def test_a_tiny_ablation_runs_real_evaluations_and_tabulates_them(tmp_path):
    cfg = AblationConfig(out=str(tmp_path), maps=(0, 1), episodes=1, rows=("paper", "default"), workers=1, oracle_lookahead=4)
    results = run(cfg)
    assert [name for name, _, _ in results] == ["paper", "default"]
    for name, _, by_method in results:
        assert set(by_method) == {"goal", "oracle"}
        assert (tmp_path / name / "episodes-oracle.csv").exists()
    table = summary(cfg, results)
    assert "| paper |" in table and "| default |" in table and "uses the simulator" in table
    with pytest.raises(ConfigError, match="unknown ablation rows"):
        run(AblationConfig(out=str(tmp_path), rows=("nope",)))
    with pytest.raises(ConfigError, match="checkpoint"):
        run(AblationConfig(out=str(tmp_path), checkpoint=("lstm=x.pt",)))
