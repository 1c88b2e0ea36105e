"""LSTM HL + MPC, paper section V-C: the LSTM Q-network selects subgoals among HAVEN's candidates (same
candidates, masking, features and history; the act-time hysteresis bonus as HAVEN), and the MPPI tracker
(actors/policies/mppi.py, default cost weights and limits) drives to them, in training and evaluation alike:
`HavenNavEnv(tracker=policy.tracker)` (actors.rollout does this for any policy with a `tracker`)."""

from __future__ import annotations

from typing import Any

from actors.policies.haven import HYSTERESIS, HavenPolicy
from actors.policies.lstm import require_lstm
from actors.policies.mppi import MPPITracker
from common.lstm_model import LSTMQNetwork
from common.networks import load_q_network


class LSTMMPCPolicy(HavenPolicy):
    def __init__(
        self, checkpoint: str = "", model: LSTMQNetwork | None = None, hysteresis: float = HYSTERESIS, **tracker: Any
    ):
        """`checkpoint`: a learner checkpoint trained with --actor.policy lstm-mpc --model.arch lstm (or pass
        `model`); `tracker` keyword arguments go to MPPITracker (keep the defaults the training env used)."""
        if model is None:
            if not checkpoint:
                raise ValueError("the lstm-mpc policy needs --checkpoint (a learner checkpoint.pt)")
            model = load_q_network(checkpoint)
        super().__init__(model=require_lstm(model, "lstm-mpc"), hysteresis=hysteresis)
        self.tracker = MPPITracker(**tracker)
