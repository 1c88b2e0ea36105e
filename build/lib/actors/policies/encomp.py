"""EnCoMP-style offline CQL baseline (Hossain et al. 2024; paper section V-C), trained by `learner.cql` from a
HAVEN run's MCAP log.

Every `decision_steps` low-level steps the policy builds HAVEN's candidates and their 16-D features from the
world (the same functions and masking as HavenNavEnv), feeds that (C, 16) block and its mask to the CQL
network, and commands v_max along the best of 8 heading bins (bin b at b * 45 deg from +x) until the next
decision. No subgoal, no controller: the network's heading is the command (a low-level policy)."""

from __future__ import annotations

import numpy as np
import torch

from actors.world import World
from common.candidates import obstacle_candidates
from common.config import CandidateConfig, EnvConfig, paper_env
from common.features import candidate_features
from common.lstm_model import HEADING_DIRECTIONS, EnCoMPQNetwork
from common.networks import load_encomp

DECISION_STEPS = 4
"""Low-level steps between decisions (1 s)."""


def candidate_state(world: World, cfg: CandidateConfig) -> tuple[np.ndarray, np.ndarray]:
    """HAVEN's current candidate features (C, 16) float32 and validity mask (C,) uint8 in `world`."""
    pos = world.position
    cands = obstacle_candidates(
        pos, world.goal, world.obstacles, world.map.centroids, world.visibility_polygons(), cfg, world.cfg.agent_radius
    )
    seen = len(world.seeing) > 0
    features = candidate_features(pos, world.velocity, world.goal, cands, world.enemies, world.obstacles, seen)
    return features, cands.mask.astype(np.uint8)


class EnCoMPPolicy:
    def __init__(
        self,
        checkpoint: str = "",
        model: EnCoMPQNetwork | None = None,
        decision_steps: int = DECISION_STEPS,
        candidates: CandidateConfig | None = None,
    ):
        """`checkpoint`: written by `python -m learner.cql` (or pass `model`); `candidates`: the candidate
        rules (default: the SPEC's, which the logged HAVEN run used)."""
        if model is None:
            if not checkpoint:
                raise ValueError("the encomp policy needs --checkpoint (written by python -m learner.cql)")
            model = load_encomp(checkpoint)
        self.model = model.eval()
        if decision_steps < 1:
            raise ValueError(f"decision_steps must be >= 1, got {decision_steps}")
        self.decision_steps = decision_steps
        # The paper's candidates: the state EnCoMP learns from is that of HAVEN's paper-configuration log.
        self.candidates = candidates or paper_env(EnvConfig()).candidates
        if self.candidates.max_candidates != self.model.cfg.n_candidates:
            raise ValueError(
                f"the network reads {self.model.cfg.n_candidates} candidates, "
                f"the config makes {self.candidates.max_candidates}"
            )
        self._world: World | None = None

    def reset(self, world: World) -> None:
        self._world = world
        self._steps = 0
        self._u = np.zeros(2)

    def select(self, state: np.ndarray, mask: np.ndarray) -> int:
        """The greedy heading bin for a candidate state."""
        with torch.inference_mode():
            q = self.model(torch.from_numpy(state[None]), torch.from_numpy(mask[None]))[0]
        return int(q.argmax())

    def command(self, world: World) -> np.ndarray:
        if world is not self._world:
            self.reset(world)
        if self._steps % self.decision_steps == 0:
            self._u = world.cfg.v_max * HEADING_DIRECTIONS[self.select(*candidate_state(world, self.candidates))]
        self._steps += 1
        return self._u
