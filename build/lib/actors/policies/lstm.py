"""LSTM (end-to-end), paper section V-C: every high-level step the LSTM Q-network scores the 9 held control
vectors of `actors.heading_env` (v_max along 8 headings, or stop) and the best is commanded for the next
`hold_steps` low-level steps. Acts on the world directly (a low-level policy); its observations come from the
same `HeadingObserver` the training env uses, so evaluation sees exactly what training saw. Greedy, with no
hysteresis bonus (training acts the same way)."""

from __future__ import annotations

import numpy as np
import torch

from actors.heading_env import HOLD_STEPS, LOOKAHEAD, RAY_RANGE, HeadingObserver, heading_command
from actors.world import World
from common.lstm_model import LSTMQNetwork
from common.networks import load_q_network
from common.model import select_subgoal


def require_lstm(model: torch.nn.Module, method: str) -> LSTMQNetwork:
    """The model if it is an LSTM Q-network; ValueError otherwise (a DTQN must not be reported as an LSTM)."""
    if not isinstance(model, LSTMQNetwork):
        raise ValueError(
            f"the {method} policy needs an LSTM Q-network (train with --model.arch lstm), got {type(model).__name__}"
        )
    return model


class LSTMPolicy:
    def __init__(
        self,
        checkpoint: str = "",
        model: LSTMQNetwork | None = None,
        hold_steps: int = HOLD_STEPS,
        history_mode: str = "chosen",
        lookahead: float = LOOKAHEAD,
        ray_range: float = RAY_RANGE,
    ):
        """`checkpoint`: a learner checkpoint trained with --actor.policy lstm --model.arch lstm (or pass
        `model`). The other arguments must match the training env's (their defaults do)."""
        if model is None:
            if not checkpoint:
                raise ValueError("the lstm policy needs --checkpoint (a learner checkpoint.pt)")
            model = load_q_network(checkpoint)
        self.model = require_lstm(model, "lstm").eval()
        if hold_steps < 1:
            raise ValueError(f"hold_steps must be >= 1, got {hold_steps}")
        self.hold_steps = hold_steps
        self.observer = HeadingObserver(self.model.cfg.history, history_mode, lookahead, ray_range)
        self._world: World | None = None

    def reset(self, world: World) -> None:
        self._world = world
        self.observer.reset()
        self._steps = 0
        self._u = np.zeros(2)

    def select(self, obs: dict[str, np.ndarray]) -> int:
        """The greedy action for a heading observation."""
        with torch.inference_mode():
            q = self.model(torch.from_numpy(obs["obs"][None]), torch.from_numpy(obs["pad_mask"][None]))[0].numpy()
        return select_subgoal(q, obs["obs_mask"], None)

    def command(self, world: World) -> np.ndarray:
        if world is not self._world:
            self.reset(world)
        if self._steps % self.hold_steps == 0:
            action = self.select(self.observer.observe(world))
            self.observer.commit(action)
            self._u = heading_command(action, world.cfg.v_max)
        self._steps += 1
        return self._u
