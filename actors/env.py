"""`HavenNav-v0`: one step = one high-level decision (SPEC sections 2-3).

The action is a candidate index (Discrete(C) with a validity mask in the observation and in
`info["action_mask"]`); the env then tracks that subgoal with a low-level tracker (the hiding tracker by
default, the potential field in the paper configuration) for up to H low-level steps, until the subgoal is
reached (paper generator only), the goal is reached or the episode ends (one `actors.smdp.smdp_step`). The
reward is the decision's SMDP return R = sum_j gamma^j r_j, and `info["discount"]` is
gamma^tau, which is what a Q-learner bootstraps with. `info["rewards"]` has each reward term summed over the
decision (undiscounted, like highway-env), `info["cost"]` the exposure seconds (Safety-Gymnasium convention).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from actors.controller import PotentialFieldController
from actors.imagination import Imagination
from actors.smdp import Hold, SMDPEnv, smdp_step
from actors.tracker import HidingTracker
from actors.world import StepResult, World
from common.candidates import Candidates, make_candidates, subgoal_reached, tracking_target
from common.config import TRACKERS, EnvConfig
from common.features import History, candidate_features, feature_hypotheses, feature_names, via_hypotheses

#: (world, target) -> command u for one low-level step.
Tracker = Callable[[World, np.ndarray], np.ndarray]
#: Every raw feature is a position, speed, distance or count inside the 20 x 20 m workspace.
FEATURE_BOUND = 50.0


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


class HavenNavEnv(SMDPEnv):
    """Subgoal selection in the HAVEN world.

    reset(seed=..., options={"map_seed": m, "episode_seed": e}) fixes the episode; without options the seeds
    are drawn from `map_seeds` (or any 31-bit seed) with the env's np_random. The pipeline (candidate
    generator, feature schema, reward shaping, H, tracker) is the config's (SPEC section 7); `tracker`
    overrides the config's tracker (LSTM HL + MPC passes its MPPI tracker).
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
        if self.config.tracker not in TRACKERS:
            raise ValueError(f"unknown tracker {self.config.tracker!r}; known: {', '.join(TRACKERS)}")
        self.n_features = len(feature_names(cc.features))
        self.map_seeds = None if map_seeds is None else list(map_seeds)
        if tracker is None and self.config.tracker == "hiding":
            tracker = HidingTracker(self.config.hiding)
        self.tracker = tracker
        self.render_mode = render_mode
        C, k = cc.max_candidates, cc.history
        self.observation_space = spaces.Dict(
            {
                "obs": spaces.Box(-FEATURE_BOUND, FEATURE_BOUND, (C, k, self.n_features), np.float32),
                "obs_mask": spaces.Box(0, 1, (C,), np.uint8),
                "pad_mask": spaces.Box(0, 1, (k,), np.uint8),
            }
        )
        self.action_space = spaces.Discrete(C)
        self.world: World | None = None
        self.history = History(k, cc.history_mode)
        self.subgoals: list[np.ndarray] = []
        self.prev_id: int | None = None

    # -- gym API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        map_seed, episode_seed = episode_seeds(self.np_random, self.map_seeds, options)
        self.world = World(self.config.world, map_seed, episode_seed)
        wc = self.world.cfg
        self.controller = PotentialFieldController(self.config.controller, wc.v_max, wc.agent_radius, wc.bounds)
        cc = self.config.candidates
        self.imagination = Imagination(
            self.config.hiding, wc, self.world.obstacles, cc.imagine_steps, cc.imagine_draws,
            np.random.default_rng([map_seed, episode_seed, 0x494D4147]),
        ) if cc.features == "imagined" else None  # fmt: skip
        self.history.reset()
        self.subgoals = []
        self.prev_id = None
        self.episode_return = 0.0
        self.decisions = 0
        obs = self._observe()
        return obs, self._info()

    def step(self, action):
        if self.world is None or self.world.done:
            raise RuntimeError("call reset() before step()")
        cc, world = self.config.candidates, self.world
        try:
            action = int(action)
        except (TypeError, ValueError):
            action = -1
        invalid = not (0 <= action < cc.max_candidates and self.cands.mask[action])
        if invalid:  # e.g. a random sample from action_space: fall back to the goal, which is always valid
            action = 0
        self.history.commit(self.features[action])
        self.subgoals.append(self.cands.points[action].copy())
        self.prev_id = int(self.cands.ids[action])
        self.decisions += 1
        hold = self.hold(world, self.controller, action)
        return self._step_outputs(hold, self._observe(), invalid)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from actors.render import render_rgb

        return render_rgb(self.world, self.subgoals, self.cands)

    # -- one decision -----------------------------------------------------------------------------------
    def hold(
        self,
        world: World,
        controller: PotentialFieldController,
        action: int,
        steps: int | None = None,
        tracker: Tracker | None = None,
    ) -> Hold:
        """Track this decision's candidate `action` in `world` for up to `steps` (default H) low-level steps,
        until the subgoal is reached (SPEC section 2's rule, `subgoal_reached`) or the episode ends, and
        return what happened with the reward (one `actors.smdp.smdp_step`). The env's own step runs it on its
        world and tracker; the oracle on clones of both (`tracker` replaces the env's).
        """
        cc, rc = self.config.candidates, self.config.reward
        cands = self.cands
        tx, ty = cands.points[action].tolist()
        gx, gy = world.goal.tolist()
        # The tracker drives to the approach point (the goal itself for the goal) with the chosen obstacle as
        # cover: a centroid lies inside its obstacle, so aiming at it only makes the agent circle it.
        aim = cands.approach[action].copy()
        cover = int(cands.obstacle[action])
        paper = rc.shaping == "paper"
        x0, y0, x1, y1 = world.cfg.bounds
        reach = math.hypot(x1 - x0, y1 - y0)  # D: no goal distance exceeds it, so Phi >= 0
        x, y = world.xy
        d_sub, d_goal = math.hypot(x - tx, y - ty), math.hypot(x - gx, y - gy)

        def shaping(result: StepResult) -> tuple[float, float, float, bool]:
            nonlocal d_sub, d_goal
            x, y = world.xy
            new_sub, new_goal = math.hypot(x - tx, y - ty), math.hypot(x - gx, y - gy)
            if paper:
                r_progress = rc.w_progress * (d_sub - new_sub)
                r_goal_progress = rc.w_goal_progress * (d_goal - new_goal)
            else:  # gamma Phi(s') - Phi(s), Phi = w (D - d_goal)
                r_progress = 0.0
                r_goal_progress = rc.w_potential * ((rc.gamma - 1.0) * reach + d_goal - rc.gamma * new_goal)
            d_sub, d_goal = new_sub, new_goal
            reached_sub = subgoal_reached(cc, cands, action, (x, y))
            r_subgoal = rc.b_subgoal if paper and reached_sub and not result.reached_goal else 0.0
            return r_progress, r_goal_progress, r_subgoal, reached_sub

        limit = cc.decision_steps if steps is None else steps
        chosen = int(cands.ids[action])

        def command() -> np.ndarray:
            return self.track(world, controller, tracking_target(chosen, aim, world.xy), cover, tracker)

        return smdp_step(world, rc, command, shaping, limit)

    def track(
        self,
        world: World,
        controller: PotentialFieldController,
        target: np.ndarray,
        cover: int = -1,
        tracker: Tracker | None = None,
    ) -> np.ndarray:
        """The low-level command toward a subgoal's approach point: the tracker, else HAVEN's potential field,
        which lets the agent close in on the `cover` obstacle."""
        tracker = tracker or self.tracker
        if tracker is not None:
            return tracker(world, target)
        return controller.force(
            world.position, target, world.obstacles, world.enemies, world.enemy_velocity, world.seeing, cover
        )

    # -- internals -----------------------------------------------------------------------------------
    def _observe(self) -> dict[str, np.ndarray]:
        world = self.world
        pos = world.position
        cc = self.config.candidates
        # The per-enemy polygons go to the paper's mask as they are: testing a few points against each is
        # cheaper than building their union. The cover generator tests lines of sight itself.
        visible = world.visibility_polygons() if cc.generator == "paper" else None
        cands: Candidates = make_candidates(
            cc, pos, world.goal, world.obstacles, world.map.centroids, visible, world.cfg.agent_radius,
            world.enemies, world.enemy_velocity, world.cfg.bounds,
        )  # fmt: skip
        self.cands = cands
        imagined = None
        if self.imagination is not None:
            imagined = self.imagination(
                cands, pos, world.velocity, world.goal, world.enemies, world.enemy_velocity, cc.decision_steps
            )
        self.features = candidate_features(
            pos, world.velocity, world.goal, cands, world.enemies, world.obstacles, len(world.seeing) > 0,
            cc.features, world.enemy_velocity, world.cfg.v_max,
            feature_hypotheses(tuple(cc.feature_heading_spread), world.cfg.enemy_turn_std, world.cfg.dt),
            cc.decision_steps * world.cfg.dt, via_hypotheses(world.cfg.enemy_turn_std, world.cfg.dt), imagined,
        )  # fmt: skip
        seq, pad = self.history.build(self.features)
        return {"obs": seq, "obs_mask": cands.mask.astype(np.uint8), "pad_mask": pad}

    def _info(self) -> dict[str, Any]:
        return {
            "action_mask": self.cands.mask.copy(),
            # The slot that now holds the previously chosen candidate (slots are re-sorted every decision).
            "prev_action": self.cands.slot_of(self.prev_id),
            "map_seed": self.world.map_seed,
            "episode_seed": self.world.episode_seed,
        }
