"""`HavenNav-v0`: one step = one high-level decision (SPEC sections 2-3).

The action is a candidate index (Discrete(C) with a validity mask in the observation and in
`info["action_mask"]`); the env then tracks that subgoal with a low-level tracker (HAVEN's potential-field
controller by default) for up to H low-level steps, until the subgoal is reached, the goal is reached or the
episode ends. The reward is the decision's SMDP return R = sum_j gamma^j r_j, and `info["discount"]` is
gamma^tau, which is what a Q-learner bootstraps with. `info["rewards"]` has each reward term summed over the
decision (undiscounted, like highway-env), `info["cost"]` the exposure seconds (Safety-Gymnasium convention).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from actors.controller import PotentialFieldController
from actors.world import World
from common.config import EnvConfig
from common.features import N_FEATURES, Candidates, History, candidate_features, make_candidates

#: (world, target) -> command u for one low-level step.
Tracker = Callable[[World, np.ndarray], np.ndarray]
#: Every raw feature is a position, speed, distance or count inside the 20 x 20 m workspace.
FEATURE_BOUND = 50.0
REWARD_TERMS = ("progress", "goal_progress", "exposed", "collision", "time", "subgoal", "goal", "timeout")


def episode_seeds(rng: np.random.Generator, map_seeds: Sequence[int] | None, options: dict[str, Any] | None) -> tuple[int, int]:
    """(map seed, episode seed) from reset options, else drawn from `map_seeds` (or any 31-bit seed)."""
    options = options or {}
    if "map_seed" in options:
        map_seed = int(options["map_seed"])
    elif map_seeds:
        map_seed = int(rng.choice(map_seeds))
    else:
        map_seed = int(rng.integers(2**31))
    return map_seed, int(options.get("episode_seed", rng.integers(2**31)))


def episode_metrics(world: World, episode_return: float, decisions: int) -> dict[str, float]:
    """The world's SPEC section 5 metrics plus the episode's return and decision count."""
    return {**world.metrics(), "return": episode_return, "decisions": float(decisions)}


class HavenNavEnv(gym.Env):
    """Subgoal selection in the HAVEN world.

    reset(seed=..., options={"map_seed": m, "episode_seed": e}) fixes the episode; without options the seeds
    are drawn from `map_seeds` (or any 31-bit seed) with the env's np_random.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        config: EnvConfig | None = None,
        map_seeds: Sequence[int] | None = None,
        tracker: Tracker | None = None,
        render_mode: str | None = None,
    ):
        self.config = config or EnvConfig()
        cc = self.config.candidates
        self.map_seeds = None if map_seeds is None else list(map_seeds)
        self._tracker = tracker
        self.render_mode = render_mode
        C, k = cc.max_candidates, cc.history
        self.observation_space = spaces.Dict(
            {
                "obs": spaces.Box(-FEATURE_BOUND, FEATURE_BOUND, (C, k, N_FEATURES), np.float32),
                "obs_mask": spaces.Box(0, 1, (C,), np.uint8),
                "pad_mask": spaces.Box(0, 1, (k,), np.uint8),
            }
        )
        self.action_space = spaces.Discrete(C)
        self.world: World | None = None
        self.history = History(k, cc.history_mode)
        self.subgoals: list[np.ndarray] = []
        self.prev_action: int | None = None

    # -- gym API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        map_seed, episode_seed = episode_seeds(self.np_random, self.map_seeds, options)
        wc = self.config.world
        self.world = World(wc, map_seed, episode_seed)
        self.controller = PotentialFieldController(self.config.controller, wc.v_max, wc.agent_radius, wc.bounds)
        self.history.reset()
        self.subgoals = []
        self.prev_action = None
        self.episode_return = 0.0
        self.decisions = 0
        obs = self._observe()
        return obs, self._info()

    def step(self, action):
        if self.world is None or self.world.done:
            raise RuntimeError("call reset() before step()")
        cc, rc, world = self.config.candidates, self.config.reward, self.world
        try:
            action = int(action)
        except (TypeError, ValueError):
            action = -1
        invalid = not (0 <= action < cc.max_candidates and self.cands.mask[action])
        if invalid:  # e.g. a random sample from action_space: fall back to the goal, which is always valid
            action = 0
        self.history.commit(self.features[action])
        target = self.cands.points[action].copy()
        tx, ty = target.tolist()
        ax, ay = self.cands.approach[action].tolist()
        gx, gy = world.goal.tolist()
        is_goal = action == 0
        # The tracker drives to the approach point (the goal itself for the goal) with the chosen obstacle as
        # cover: the centroid lies inside the obstacle, so aiming at it only makes the agent circle it.
        aim = self.cands.approach[action].copy()
        cover = int(self.cands.obstacle[action])
        self.subgoals.append(target)
        self.prev_action = action
        self.decisions += 1

        # Reward terms as plain floats (this loop runs every low-level step); r sums them in REWARD_TERMS order.
        progress = goal_progress = exposed = collision = time = subgoal = goal = timeout = 0.0
        ret, disc, tau = 0.0, 1.0, 0
        x, y = world.xy
        d_sub, d_goal = math.hypot(x - tx, y - ty), math.hypot(x - gx, y - gy)
        exposed_steps = 0
        result = None
        while tau < cc.decision_steps:
            result = world.step(self.track(aim, cover))
            tau += 1
            x, y = world.xy
            new_sub, new_goal = math.hypot(x - tx, y - ty), math.hypot(x - gx, y - gy)
            r_progress = rc.w_progress * (d_sub - new_sub)
            r_goal_progress = rc.w_goal_progress * (d_goal - new_goal)
            r_exposed = -rc.w_exposed * result.seen
            r_collision = -rc.w_collision * result.collision
            r_time = -rc.w_time
            d_sub, d_goal = new_sub, new_goal
            exposed_steps += result.seen
            reached_sub = not is_goal and (
                d_sub <= cc.subgoal_reached or math.hypot(x - ax, y - ay) <= cc.approach_reached
            )
            r_subgoal = rc.b_subgoal if reached_sub and not result.reached_goal else 0.0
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
            ret += disc * r
            disc *= rc.gamma
            if world.done or reached_sub:
                break
        terms = dict(zip(REWARD_TERMS, (progress, goal_progress, exposed, collision, time, subgoal, goal, timeout)))
        self.episode_return += sum(terms.values())
        terminated = result.terminated
        truncated = result.truncated
        obs = self._observe()
        info = self._info()
        info.update(
            discount=disc,
            tau=tau,
            rewards=terms,
            cost=exposed_steps * world.cfg.dt,
            invalid_action=invalid,
            is_success=bool(world.success),
        )
        if terminated or truncated:
            info["episode_metrics"] = self.episode_metrics()
        return obs, float(ret), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from actors.render import render_rgb

        return render_rgb(self.world, self.subgoals, self.cands)

    # -- internals -----------------------------------------------------------------------------------
    def track(self, target: np.ndarray, cover: int = -1) -> np.ndarray:
        """The low-level command toward a subgoal's approach point: the given tracker, else HAVEN's potential
        field, which lets the agent close in on the `cover` obstacle."""
        world = self.world
        if self._tracker is not None:
            return self._tracker(world, target)
        return self.controller.force(
            world.position, target, world.obstacles, world.enemies, world.enemy_velocity, world.seeing, cover
        )

    def _observe(self) -> dict[str, np.ndarray]:
        world = self.world
        pos = world.position
        # The per-enemy polygons go to the mask as they are: testing 9 points against each is cheaper than
        # building their union.
        cands: Candidates = make_candidates(
            pos, world.goal, world.obstacles, world.map.centroids, world.visibility_polygons(),
            self.config.candidates, world.cfg.agent_radius,
        )  # fmt: skip
        self.cands = cands
        self.features = candidate_features(
            pos, world.velocity, world.goal, cands, world.enemies, world.obstacles, len(world.seeing) > 0
        )
        seq, pad = self.history.build(self.features)
        return {"obs": seq, "obs_mask": cands.mask.astype(np.uint8), "pad_mask": pad}

    def _info(self) -> dict[str, Any]:
        return {
            "action_mask": self.cands.mask.copy(),
            "prev_action": self.prev_action,
            "map_seed": self.world.map_seed,
            "episode_seed": self.world.episode_seed,
        }

    def episode_metrics(self) -> dict[str, float]:
        return episode_metrics(self.world, self.episode_return, self.decisions)

