"""Potential Fields + Predicted FoV Unions (paper section V-C): HAVEN's own low-level controller aimed
straight at the goal, with no high level."""

from __future__ import annotations

import numpy as np

from actors.controller import PotentialFieldController
from actors.world import World
from common.config import ControllerConfig


class PotentialFieldPolicy:
    """The controller's F_tot toward the goal at every step."""

    def __init__(self, cfg: ControllerConfig | None = None):
        self.cfg = cfg or ControllerConfig()
        self.controller: PotentialFieldController | None = None

    def reset(self, world: World) -> None:
        wc = world.cfg
        self.controller = PotentialFieldController(self.cfg, wc.v_max, wc.agent_radius, wc.bounds)

    def command(self, world: World) -> np.ndarray:
        return self.controller.force(
            world.position, world.goal, world.obstacles, world.enemies, world.enemy_velocity, world.seeing
        )
