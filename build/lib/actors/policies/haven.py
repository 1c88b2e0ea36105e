"""HAVEN: the trained DTQN picks subgoals (masked argmax with the hysteresis bonus), the tracker of its
pipeline follows them (inside HavenNavEnv). Evaluation is greedy (epsilon = 0). A checkpoint records the
pipeline it was trained in (common/pipeline.py); `env_config` rebuilds it on the evaluator's world."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from common.checkpoint import load_checkpoint
from common.networks import load_dtqn
from common.config import EnvConfig, method_env
from common.features import feature_names
from common.model import DTQN, select_subgoal
from common.pipeline import env_from_record

HYSTERESIS = 0.15
"""beta_H, added to the previous subgoal's Q at act time (SPEC section 3)."""


class HavenPolicy:
    def __init__(
        self, checkpoint: str = "", model: DTQN | None = None, hysteresis: float = HYSTERESIS, method: str = "haven"
    ):
        """`checkpoint`: a learner checkpoint.pt (or pass `model`, e.g. the newest weights while training, which
        then runs in `method`'s configuration of the evaluator's env)."""
        self.pipeline = None
        self.method = method
        if model is None:
            if not checkpoint:
                raise ValueError(f"the {method} policy needs --checkpoint (a learner checkpoint.pt)")
            model = load_dtqn(checkpoint)
            self.pipeline = load_checkpoint(checkpoint).get("pipeline")
            self.from_checkpoint = True
        else:
            self.from_checkpoint = False
        self.model = model.eval()
        self.hysteresis = hysteresis

    def env_config(self, base: EnvConfig) -> EnvConfig:
        """The pipeline this network was trained in, on `base`'s world; ValueError when the network cannot
        read that pipeline's features."""
        env = env_from_record(self.pipeline, base) if self.from_checkpoint else method_env(self.method, base)
        width = len(feature_names(env.candidates.features))
        if width != self.model.cfg.n_features:
            raise ValueError(
                f"the network reads {self.model.cfg.n_features} features per candidate, its pipeline's "
                f"{env.candidates.features!r} schema has {width}"
            )
        return env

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
