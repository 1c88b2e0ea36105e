"""HAVEN: the trained DTQN picks subgoals (masked argmax with the hysteresis bonus), the potential-field
controller tracks them (inside HavenNavEnv). Evaluation is greedy (epsilon = 0)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from common.checkpoint import load_dtqn
from common.model import DTQN, select_subgoal

HYSTERESIS = 0.15
"""beta_H, added to the previous subgoal's Q at act time (SPEC section 3)."""


class HavenPolicy:
    def __init__(self, checkpoint: str = "", model: DTQN | None = None, hysteresis: float = HYSTERESIS):
        if model is None:
            if not checkpoint:
                raise ValueError("the haven policy needs --checkpoint (a learner checkpoint.pt)")
            model = load_dtqn(checkpoint)
        self.model = model.eval()
        self.hysteresis = hysteresis

    @property
    def history(self) -> int:
        """k of the network: the env must build histories of this length (1 for the memory-less ablation)."""
        return self.model.cfg.history

    def reset(self) -> None:
        pass

    def q_values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        with torch.inference_mode():
            return self.model(torch.from_numpy(obs["obs"][None]), torch.from_numpy(obs["pad_mask"][None]))[0].numpy()

    def select(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        return select_subgoal(self.q_values(obs), obs["obs_mask"], info.get("prev_action"), self.hysteresis)
