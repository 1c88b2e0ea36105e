"""The oracle (SPEC section 8): a reference that uses the simulator, not a deployable method.

At each decision it clones the world (enemy random generator and contact state included, `World.clone`) and
the tracker, tracks every valid candidate in its own clone for the lookahead, and chooses the cheapest:
exposed seconds plus `w_time` times an estimate of the time still to the goal (the steps spent, then the
straight-line distance left at the speed cap; zero once the goal is reached). Fair clones (the default) draw
fresh enemy noise, the same draw for every candidate: the oracle knows the present and the dynamics, not the
future. With `fair=False` each clone replays the world's own generator: it knows the future noise too.

`continuation` rolls the goal selector on past the candidate and `samples` averages several noise draws. It
is the reference each selector over the same candidates and tracker is measured against, not a proven
bound: the rollout is seen less than the 20-step lookahead on some units (docs/evaluation.md, "The oracle
and regret"). Each subgoal method's regret is its exposure minus the oracle's on the same (map, episode)
units (`python -m actors eval`). It selects in the pipeline of the env config (`--env.candidates.generator
paper --env.tracker pf ...` is the paper's reference).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

USES_SIMULATOR = "uses the simulator, not deployable"


class OraclePolicy:
    def __init__(
        self,
        lookahead: int = 0,
        w_time: float = 0.1,
        fair: bool = True,
        seed: int = 0,
        continuation: int = 0,
        samples: int = 1,
    ):
        """
        Args:
            lookahead: low-level steps each candidate is tried for; 0 = the decision period H.
            w_time: weight of the time-to-goal estimate (s) against exposed seconds.
            fair: fresh enemy noise in the clones (SPEC section 8's fair oracle); False replays the future.
            seed: base of the fresh-noise draws (combined with the episode's seeds).
            continuation: low-level steps each clone then tracks the goal after the candidate's lookahead, which
                fills one horizon of lookahead + continuation steps whenever the candidate's hold ends (a rollout
                of the goal selector: the cost sees where a candidate leaves the agent); 0 = none.
            samples: fresh-noise draws per decision, each shared by every candidate; a candidate's cost is its
                mean over them (fair clones only).
        """
        if lookahead < 0 or w_time < 0 or continuation < 0:
            raise ValueError("need lookahead >= 0, w_time >= 0 and continuation >= 0")
        if samples < 1 or (samples > 1 and not fair):
            raise ValueError("need samples >= 1, and samples = 1 when fair=False (the future is one draw)")
        self.lookahead = lookahead
        self.w_time = w_time
        self.fair = fair
        self.seed = seed
        self.continuation = continuation
        self.samples = samples
        self.env = None

    def attach(self, env) -> None:
        """The env whose world it clones (`actors.rollout.run_episode` attaches it after reset)."""
        self.env = env
        world = env.world
        self.rng = np.random.default_rng([self.seed, world.map_seed, world.episode_seed, 0x4F52])

    def reset(self) -> None:
        pass

    def costs(self, obs: dict[str, np.ndarray]) -> dict[int, float]:
        """The lookahead cost of every valid candidate."""
        return self.evaluate(obs)[0]

    def evaluate(self, obs: dict[str, np.ndarray]) -> tuple[dict[int, float], dict[int, float]]:
        """Every valid candidate's lookahead cost and, from the same rollouts, its exposed seconds (means over
        the decision's noise draws)."""
        if self.env is None:
            raise RuntimeError("the oracle needs attach(env) before it can select")
        noises = [int(self.rng.integers(2**63)) for _ in range(self.samples)]
        costs, exposed = {}, {}
        for action in np.flatnonzero(obs["obs_mask"]).tolist():
            rollouts = [self._rollout(action, noise) for noise in noises]
            costs[action] = sum(seen + self.w_time * time for seen, time in rollouts) / len(rollouts)
            exposed[action] = sum(seen for seen, _ in rollouts) / len(rollouts)
        return costs, exposed

    def _rollout(self, action: int, noise: int) -> tuple[float, float]:
        """Exposed seconds and the time estimate (s) of tracking `action` in one clone."""
        env, world = self.env, self.env.world
        cfg = world.cfg
        steps = self.lookahead or env.config.candidates.decision_steps
        clone = world.clone(np.random.default_rng(noise) if self.fair else None)
        # A shallow copy keeps a stateful tracker's (MPPI's warm start) present state out of the real one;
        # the hiding tracker is stateless and the potential field's stall state is copied whole.
        tracker = copy.copy(env.tracker) if env.tracker is not None else None
        controller = copy.deepcopy(env.controller)
        hold = env.hold(clone, controller, action, steps, tracker)
        exposed, spent = hold.exposed_steps, hold.steps
        if self.continuation and not clone.done:
            # The goal (slot 0) for the rest of one horizon, whenever the candidate's hold ended.
            rest = env.hold(clone, controller, 0, steps + self.continuation - hold.steps, tracker)
            exposed, spent = exposed + rest.exposed_steps, spent + rest.steps
        left = 0.0 if clone.success else math.hypot(*(clone.goal - clone.position)) / cfg.v_max
        return exposed * cfg.dt, spent * cfg.dt + left

    def select(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        costs = self.costs(obs)
        return min(costs, key=costs.get)
