"""The trained networks kept in docs/results/networks are the ones the docs say: each loads with the project's
own loaders, was trained in the pipeline its name claims and drives an episode as its method."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from actors.ablation import paper_prices
from actors.policies import make_policy
from actors.rollout import run_episode
from common.checkpoint import load_checkpoint
from common.config import DemoConfig, EnvConfig, WorldConfig, to_dict
from common.model import DTQN
from common.networks import load_dtqn
from common.pipeline import env_from_record, settings_read

NETWORKS = Path(__file__).resolve().parents[1] / "docs" / "results" / "networks"


def k1(env: EnvConfig) -> EnvConfig:
    return dataclasses.replace(env, candidates=dataclasses.replace(env.candidates, history=1))


def lookahead(env: EnvConfig) -> EnvConfig:
    return dataclasses.replace(env, candidates=dataclasses.replace(env.candidates, features="lookahead"))


DEFAULT = "haven-im-rdemo-r30-seed0-2009ep.pt"
"""The default's network: the README's first row, trained by the quick start as written."""

# name: (method, the pipeline it was trained in)
CLAIMS = {
    "haven-im-rdemo-r30-seed0-2009ep.pt": ("haven", EnvConfig()),
    "haven-im-rdemo-r30-seed1-2113ep.pt": ("haven", EnvConfig()),
    "haven-im-rdemo-r30-seed2-2248ep.pt": ("haven", EnvConfig()),
    "haven-im-rdemo-r30-seed0.pt": ("haven", EnvConfig()),
    "haven-k1-im-rdemo-r30-seed0.pt": ("haven-k1", k1(EnvConfig())),
    "haven-im-seed0.pt": ("haven", paper_prices(EnvConfig())),
    "haven-im-rdemo10-seed0.pt": ("haven", paper_prices(EnvConfig())),
    "haven-k1-im-seed0.pt": ("haven-k1", k1(paper_prices(EnvConfig()))),
    "haven-k1-im-rdemo10-seed0.pt": ("haven-k1", k1(paper_prices(EnvConfig()))),
    "haven-la-seed0.pt": ("haven", lookahead(paper_prices(EnvConfig()))),
    "haven-k1-la-seed0.pt": ("haven-k1", k1(lookahead(paper_prices(EnvConfig())))),
}


def test_every_network_in_git_is_claimed_here():
    assert sorted(p.name for p in NETWORKS.glob("*.pt")) == sorted(CLAIMS)


@pytest.mark.parametrize("name", sorted(CLAIMS))
def test_a_network_in_git_was_trained_in_its_pipeline_and_runs_an_episode(name):
    method, pipeline = CLAIMS[name]
    path = NETWORKS / name
    trained_in = env_from_record(load_checkpoint(path)["pipeline"], EnvConfig())
    assert settings_read(trained_in) == settings_read(pipeline), f"{name} was trained in another pipeline"
    net = load_dtqn(path)
    assert isinstance(net, DTQN) and net.cfg.history == pipeline.candidates.history
    short = EnvConfig(world=WorldConfig(max_steps=40))
    assert run_episode(make_policy(method, checkpoint=str(path)), True, short, 0, 0)["steps"] > 0


def test_the_defaults_network_was_trained_with_todays_default_demonstrations():
    trained_with = load_checkpoint(NETWORKS / DEFAULT)["config"]
    assert trained_with["actor"]["policy"] == "haven"
    assert trained_with["demos"] == to_dict(DemoConfig()), "the default's training changed: retrain the network in git"
