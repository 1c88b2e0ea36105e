"""`HeadingNav-v0`: the end-to-end LSTM baseline's env (paper section V-C), one step = one held 2D command.

The action is one of C = 9 discrete control vectors: v_max along one of 8 headings (action b points at
b * 45 deg, counter-clockwise from +x) or stop (action 8). The command is held for `hold_steps` low-level
steps (4 = 1 s, one high-level step) of the same World integrator every method drives. The observation has
HavenNav's layout, so the actors' wire, the replay and the Double-DQN learner take it unchanged: per action a
16-D feature vector (`HEADING_FEATURE_NAMES`), in a k-step history of the features of the actions chosen at
the last k-1 steps (`common.features.History`, the same "chosen" or "tile" modes), all 9 actions valid.

Features of action a with unit direction h_a (zero for stop); every raw value has the unit and range of the
HAVEN feature in the same slot, so the DTQN's fixed normalization (common/model.py) fits both schemas:

| slot | name | meaning |
|---|---|---|
| 0-6 | x, y, vx, vy, gx-x, gy-y, d_goal | agent pose, velocity, goal delta and distance (as HAVEN) |
| 7 | clear_nearest | agent surface to the nearest obstacle or wall (m) |
| 8 | enemy_facing | cos(nearest enemy's heading, its bearing to the agent): 1 = looking at the agent; 0 if none |
| 9, 10 | lx-x, ly-y | look-ahead displacement: min(lookahead, clear_heading) h_a (m) |
| 11 | clear_heading | free distance along h_a, disc to obstacle or wall, capped at `ray_range` (stop: the cap) |
| 12 | n_enemy | enemies in the world |
| 13 | d_min_enemy | look-ahead point to the nearest enemy (m; 30 without enemies) |
| 14 | n_vis | enemies that would see the look-ahead point (sector or ring, line of sight) |
| 15 | seen | 1 if an enemy sees the agent now |

The look-ahead point p + (lx-x, ly-y) is where the disc's centre can get along h_a within `lookahead` m,
stopped short of the first obstacle: the per-action analogue of HAVEN's candidate approach point.

Reward per low-level step: HavenNav's terms with the goal as the standing subgoal, w_progress and
w_goal_progress both on goal progress d_{t-1}^goal - d_t^goal (HavenNav's reward when the goal is the chosen
subgoal), -w_exposed 1[seen], -w_collision 1[contact], -w_time, b_goal on success, p_fail on timeout; no
b_subgoal (there are no subgoals). The step's reward is the SMDP return over the held steps and
`info["discount"]` is gamma^tau, exactly as in HavenNav (the same `actors.smdp.smdp_step`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from actors.env import FEATURE_BOUND, episode_seeds
from actors.smdp import SMDPEnv, smdp_step
from actors.world import StepResult, World
from common.config import EnvConfig
from common.features import N_FEATURES, NO_ENEMY_DISTANCE, History
from common.geometry import EnemyState, Obstacles, cast_rays, seen_by
from common.lstm_model import HEADING_ANGLES, HEADING_DIRECTIONS, N_HEADING_BINS

HEADING_FEATURE_NAMES: tuple[str, ...] = (
    "x", "y", "vx", "vy", "gx-x", "gy-y", "d_goal", "clear_nearest", "enemy_facing",
    "lx-x", "ly-y", "clear_heading", "n_enemy", "d_min_enemy", "n_vis", "seen",
)  # fmt: skip
"""The 16 per-action features, in order (see the module docstring)."""
STOP = N_HEADING_BINS
"""Index of the stop action."""
N_ACTIONS = N_HEADING_BINS + 1
ACTION_DIRECTIONS = np.concatenate([HEADING_DIRECTIONS, np.zeros((1, 2))])
"""(9, 2): the unit direction of each action, zero for stop."""
ACTION_DIRECTIONS.flags.writeable = False
HOLD_STEPS = 4
"""Low-level steps each action is held (4 x 0.25 s = 1 s)."""
LOOKAHEAD = 2.0
"""How far ahead along a heading visibility and enemy distance are measured (m)."""
RAY_RANGE = 5.0
"""Cap of clear_heading (m): the enemies' FoV range, beyond which nothing nearby matters."""


def heading_features(
    position: np.ndarray,
    velocity: np.ndarray,
    goal: np.ndarray,
    obstacles: Obstacles,
    ray_edges: np.ndarray,
    bounds: tuple[float, float, float, float],
    enemies: EnemyState,
    seen: bool,
    agent_radius: float,
    lookahead: float = LOOKAHEAD,
    ray_range: float = RAY_RANGE,
) -> np.ndarray:
    """(9, 16) float32 features of the 9 actions, in `HEADING_FEATURE_NAMES` order (module docstring).

    `ray_edges` are the edges rays stop at: the obstacles' and the walls' (World.ray_edges).
    """
    p = np.asarray(position, dtype=float)
    f = np.zeros((N_ACTIONS, N_FEATURES))
    g = np.asarray(goal, dtype=float) - p
    f[:, 0:2] = p
    f[:, 2:4] = velocity
    f[:, 4:6] = g
    f[:, 6] = math.hypot(*g)
    x0, y0, x1, y1 = bounds
    walls = min(p[0] - x0, x1 - p[0], p[1] - y0, y1 - p[1])
    f[:, 7] = min(obstacles.distance(p), walls) - agent_radius
    free = np.full(N_ACTIONS, float(ray_range))
    ray = cast_rays(p, HEADING_ANGLES, ray_range + agent_radius, ray_edges)
    free[:N_HEADING_BINS] = np.clip(ray - agent_radius, 0.0, ray_range)
    ahead = np.minimum(free, lookahead)[:, None] * ACTION_DIRECTIONS  # zero for stop
    f[:, 9:11] = ahead
    f[:, 11] = free
    f[:, 12] = enemies.count
    if enemies.count:
        look = p + ahead
        diff = look[:, None, :] - enemies.pos[None]
        f[:, 13] = np.hypot(diff[..., 0], diff[..., 1]).min(axis=1)
        f[:, 14] = seen_by(look, enemies, obstacles).sum(axis=1)
        to_agent = p - enemies.pos
        dist = np.hypot(to_agent[:, 0], to_agent[:, 1])
        m = int(np.argmin(dist))
        cos_h, sin_h, _ = enemies.trig
        f[:, 8] = 1.0 if dist[m] < 1e-9 else (cos_h[m] * to_agent[m, 0] + sin_h[m] * to_agent[m, 1]) / dist[m]
    else:
        f[:, 13] = NO_ENEMY_DISTANCE
    f[:, 15] = float(seen)
    return f.astype(np.float32)


def observe_headings(world: World, lookahead: float = LOOKAHEAD, ray_range: float = RAY_RANGE) -> np.ndarray:
    """`heading_features` of the world's current state."""
    cfg = world.cfg
    return heading_features(
        world.position, world.velocity, world.goal, world.obstacles, world.ray_edges, cfg.bounds, world.enemies,
        len(world.seeing) > 0, cfg.agent_radius, lookahead, ray_range,
    )  # fmt: skip


def heading_command(action: int, v_max: float) -> np.ndarray:
    """The command u (2,) of an action: v_max along its heading, zero for stop."""
    return v_max * ACTION_DIRECTIONS[action]


class HeadingObserver:
    """The heading observation with its k-step history, shared by HeadingNavEnv and the end-to-end LSTM
    policy so that training and evaluation see the same numbers by construction."""

    def __init__(
        self, history: int, history_mode: str = "chosen", lookahead: float = LOOKAHEAD, ray_range: float = RAY_RANGE
    ):
        self.history = History(history, history_mode)
        self.lookahead = lookahead
        self.ray_range = ray_range
        self.features = np.zeros((N_ACTIONS, N_FEATURES), dtype=np.float32)

    def reset(self) -> None:
        self.history.reset()

    def observe(self, world: World) -> dict[str, np.ndarray]:
        """{"obs" (9, k, 16), "obs_mask" (9,) all ones, "pad_mask" (k,)} for the world now."""
        self.features = observe_headings(world, self.lookahead, self.ray_range)
        seq, pad = self.history.build(self.features)
        return {"obs": seq, "obs_mask": np.ones(N_ACTIONS, dtype=np.uint8), "pad_mask": pad}

    def commit(self, action: int) -> None:
        """Remember the chosen action's features (as last observed) for the next steps' histories."""
        self.history.commit(self.features[action])


class HeadingNavEnv(SMDPEnv):
    """End-to-end control in the HAVEN world: 9 held control vectors, HavenNav's observation layout.

    reset(seed=..., options={"map_seed": m, "episode_seed": e}) fixes the episode; without options the seeds
    are drawn from `map_seeds` (or any 31-bit seed) with the env's np_random. An action that is not an
    integer in [0, 9) is replaced by stop and flagged in `info["invalid_action"]`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        config: EnvConfig | None = None,
        map_seeds: Sequence[int] | None = None,
        hold_steps: int = HOLD_STEPS,
        lookahead: float = LOOKAHEAD,
        ray_range: float = RAY_RANGE,
        render_mode: str | None = None,
    ):
        self.config = config or EnvConfig()
        cc = self.config.candidates  # only k and the history mode: the actions are the env's own N_ACTIONS
        if hold_steps < 1 or lookahead <= 0 or ray_range <= 0:
            raise ValueError(
                f"need hold_steps >= 1, lookahead > 0, ray_range > 0; got {hold_steps}, {lookahead}, {ray_range}"
            )
        self.map_seeds = None if map_seeds is None else list(map_seeds)
        self.hold_steps = hold_steps
        self.render_mode = render_mode
        k = cc.history
        self.observation_space = spaces.Dict(
            {
                "obs": spaces.Box(-FEATURE_BOUND, FEATURE_BOUND, (N_ACTIONS, k, N_FEATURES), np.float32),
                "obs_mask": spaces.Box(0, 1, (N_ACTIONS,), np.uint8),
                "pad_mask": spaces.Box(0, 1, (k,), np.uint8),
            }
        )
        self.action_space = spaces.Discrete(N_ACTIONS)
        self.observer = HeadingObserver(k, cc.history_mode, lookahead, ray_range)
        self.world: World | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        map_seed, episode_seed = episode_seeds(self.np_random, self.map_seeds, options)
        self.world = World(self.config.world, map_seed, episode_seed)
        self.observer.reset()
        self.episode_return = 0.0
        self.decisions = 0
        return self.observer.observe(self.world), self._info()

    def step(self, action):
        if self.world is None or self.world.done:
            raise RuntimeError("call reset() before step()")
        rc, world = self.config.reward, self.world
        try:
            action = int(action)
        except (TypeError, ValueError):
            action = -1
        invalid = not 0 <= action < N_ACTIONS
        if invalid:
            action = STOP
        self.observer.commit(action)
        u = heading_command(action, world.cfg.v_max)
        self.decisions += 1
        gx, gy = world.goal.tolist()
        x, y = world.xy
        d_goal = math.hypot(x - gx, y - gy)

        def shaping(result: StepResult) -> tuple[float, float, float, bool]:
            nonlocal d_goal
            x, y = world.xy
            new_goal = math.hypot(x - gx, y - gy)
            terms = rc.w_progress * (d_goal - new_goal), rc.w_goal_progress * (d_goal - new_goal), 0.0, False
            d_goal = new_goal
            return terms

        hold = smdp_step(world, rc, lambda: u, shaping, self.hold_steps)
        return self._step_outputs(hold, self.observer.observe(world), invalid)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from actors.render import render_rgb

        return render_rgb(self.world, None, None)

    def _info(self) -> dict[str, Any]:
        # No "prev_action": the end-to-end policy has no hysteresis bonus (HavenPolicy.select reads it).
        return {
            "action_mask": np.ones(N_ACTIONS, dtype=bool),
            "map_seed": self.world.map_seed,
            "episode_seed": self.world.episode_seed,
        }
