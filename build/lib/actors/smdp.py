"""The SMDP step both envs take (SPEC section 3): hold a command for up to ``limit`` low-level steps of the
world and sum the reward, discounted.

One high-level step of ``HavenNavEnv`` (a subgoal tracked by the tracker) and of ``HeadingNavEnv`` (a held
heading command) is :func:`smdp_step`, and both envs are :class:`SMDPEnv`, which turns it into gymnasium's
step outputs: it returns the SMDP return R = sum_j gamma^j r_j, the discount
gamma^tau a Q-learner bootstraps with, and each reward term summed over the hold (undiscounted). The terms
every env pays alike (exposure, collision, time, goal bonus, timeout penalty) are computed here; the env
supplies the ones that depend on its target (progress, goal progress, subgoal bonus) and whether the hold
ends early (its subgoal is reached).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from actors.world import StepResult, World
from common.config import RewardConfig

REWARD_TERMS = ("progress", "goal_progress", "exposed", "collision", "time", "subgoal", "goal", "timeout")

Shaping = Callable[[StepResult], tuple[float, float, float, bool]]
"""After one low-level step (its StepResult; the world has moved): (progress, goal_progress, subgoal)
reward terms and whether the hold ends here."""


@dataclass(frozen=True)
class Hold:
    """What one SMDP step did (:func:`smdp_step`)."""

    ret: float
    """SMDP return sum_j gamma^j r_j."""
    discount: float
    """gamma^tau."""
    steps: int
    """tau, the low-level steps taken."""
    exposed_steps: int
    terms: dict[str, float]
    """Each reward term summed over the hold (undiscounted), in REWARD_TERMS order."""
    terminated: bool
    truncated: bool


def smdp_step(world: World, rc: RewardConfig, command: Callable[[], np.ndarray], shaping: Shaping, limit: int) -> Hold:
    """Step ``world`` with ``command()`` up to ``limit`` times, until the episode ends or ``shaping`` says the
    hold is over, and account the reward (see the module docstring)."""
    # Plain floats: this loop runs every low-level step. r sums the terms in REWARD_TERMS order.
    progress = goal_progress = exposed = collision = time = subgoal = goal = timeout = 0.0
    ret, disc, tau, exposed_steps = 0.0, 1.0, 0, 0
    result = None
    while tau < limit:
        result = world.step(command())
        tau += 1
        r_progress, r_goal_progress, r_subgoal, over = shaping(result)
        r_exposed = -rc.w_exposed * result.seen
        r_collision = -rc.w_collision * result.collision
        r_time = -rc.w_time
        r_goal = rc.b_goal if result.reached_goal else 0.0
        r_timeout = rc.p_fail if result.truncated else 0.0
        r = r_progress + r_goal_progress + r_exposed + r_collision + r_time + r_subgoal + r_goal + r_timeout
        progress += r_progress
        goal_progress += r_goal_progress
        exposed += r_exposed
        collision += r_collision
        time += r_time
        subgoal += r_subgoal
        goal += r_goal
        timeout += r_timeout
        exposed_steps += result.seen
        ret += disc * r
        disc *= rc.gamma
        if world.done or over:
            break
    terms = dict(zip(REWARD_TERMS, (progress, goal_progress, exposed, collision, time, subgoal, goal, timeout)))
    terminated = bool(result.terminated) if result else False
    truncated = bool(result.truncated) if result else False
    return Hold(ret, disc, tau, exposed_steps, terms, terminated, truncated)


class SMDPEnv(gym.Env):
    """What HavenNavEnv and HeadingNavEnv share around the SMDP step: the episode's return and decision
    count, and one step's outputs. A subclass sets ``world``, ``episode_return`` and ``decisions`` at reset
    and provides ``_info()`` (the info of the observation it just made)."""

    world: World | None

    def _info(self) -> dict[str, Any]:
        raise NotImplementedError

    def _step_outputs(self, hold: Hold, obs: dict[str, np.ndarray], invalid: bool) -> tuple:
        """(obs, R, terminated, truncated, info) of the step that ``hold`` was, ``obs`` observed after it.

        info adds ``discount`` (gamma^tau, what a Q-learner bootstraps with), ``tau``, ``rewards`` (each term
        summed over the step, undiscounted, like highway-env), ``cost`` (the exposure seconds,
        Safety-Gymnasium convention), ``invalid_action``, ``is_success`` and, when the episode ends,
        ``episode_metrics``.
        """
        world = self.world
        self.episode_return += sum(hold.terms.values())
        info = self._info()
        info.update(
            discount=hold.discount,
            tau=hold.steps,
            rewards=hold.terms,
            cost=hold.exposed_steps * world.cfg.dt,
            invalid_action=invalid,
            is_success=bool(world.success),
        )
        if hold.terminated or hold.truncated:
            info["episode_metrics"] = self.episode_metrics()
        return obs, float(hold.ret), hold.terminated, hold.truncated, info

    def episode_metrics(self) -> dict[str, float]:
        """The world's SPEC section 5 metrics plus the episode's return and decision count."""
        return {**self.world.metrics(), "return": self.episode_return, "decisions": float(self.decisions)}
