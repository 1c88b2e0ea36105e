"""What every method implements.

Two kinds, because the paper's methods act at two levels:
- `LowLevelPolicy`: a command u (2,) per low-level step, handed to `World.step` (the one integrator and
  speed cap). PF + FoV unions, VFH+, DWA, greedy, the end-to-end LSTM and EnCoMP are of this kind.
- `SubgoalPolicy`: a candidate index per high-level decision of `actors.env.HavenNavEnv`, which tracks the
  subgoal with a low-level tracker. HAVEN, its k = 1 ablation and LSTM HL + MPC are of this kind.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from actors.world import World


class LowLevelPolicy(Protocol):
    """Acts every dt on the full world state (enemy poses and FoVs included, as in the paper's baselines)."""

    def reset(self, world: World) -> None:
        """Start of an episode in `world`."""

    def command(self, world: World) -> np.ndarray:
        """The command u (2,) for this step; the world smooths and caps it."""


class SubgoalPolicy(Protocol):
    """Chooses a candidate subgoal from the env's observation (history tensor plus masks)."""

    def reset(self) -> None:
        """Start of an episode."""

    def select(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        """A valid candidate index for this decision."""


def run_low_level(world: World, policy: LowLevelPolicy) -> dict[str, float]:
    """Run one episode of a low-level policy to its end and return the world's metrics."""
    policy.reset(world)
    while not world.done:
        world.step(policy.command(world))
    return world.metrics()
