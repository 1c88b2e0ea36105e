"""The Q-networks by name, and their loading from checkpoints: the one factory the learner, the variable
client and the policies use.

- :func:`build_model`: the network ``ModelConfig.arch`` names, the DTQN (``common.model``) or the LSTM
  Q-network of the learned baselines (``common.lstm_model``).
- :func:`load_q_network` / :func:`load_dtqn`: the online network of a learner checkpoint (any arch / a DTQN).
- :func:`load_encomp`: the online EnCoMP network of a ``learner.cql`` checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from torch import nn

from common.checkpoint import CheckpointError, load_checkpoint
from common.config import ModelConfig
from common.lstm_model import EnCoMPQNetwork, LSTMQNetwork, encomp_from_dict
from common.model import DTQN, model_from_dict

ARCHS = ("dtqn", "lstm")
"""Values of ``ModelConfig.arch``."""


def build_model(cfg: ModelConfig) -> nn.Module:
    """The Q-network ``cfg.arch`` names: the DTQN ('dtqn') or the LSTM Q-network ('lstm')."""
    arch = cfg.arch
    if arch == "dtqn":
        return DTQN(cfg)
    if arch == "lstm":
        return LSTMQNetwork(cfg)
    raise ValueError(f"unknown ModelConfig.arch {arch!r}; known: {', '.join(ARCHS)}")


def load_q_network(path: str | Path) -> nn.Module:
    """The online network of a learner checkpoint, of whatever arch it was trained with, in eval mode."""
    state = load_checkpoint(path)
    try:
        cfg = model_from_dict(state["dqn"]["model"])
        model = build_model(cfg)
        model.load_state_dict(state["dqn"]["online"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path} holds no usable Q-network: {exc}") from None
    return model.eval()


def load_dtqn(path: str | Path) -> DTQN:
    """The online DTQN of a learner checkpoint, rebuilt from the hyperparameters it carries, in eval mode."""
    model = load_q_network(path)
    if model.cfg.arch != "dtqn":
        raise CheckpointError(f"{path} holds a {model.cfg.arch!r} network, not a DTQN")
    return model


def load_encomp(path: str | Path) -> EnCoMPQNetwork:
    """The online EnCoMP network of a ``learner.cql`` checkpoint, in eval mode."""
    state = load_checkpoint(path)
    try:
        model = EnCoMPQNetwork(encomp_from_dict(state["encomp"]["model"]))
        model.load_state_dict(state["encomp"]["online"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path} holds no usable EnCoMP network: {exc}") from None
    return model.eval()
