"""The hiding tracker: HAVEN's default low-level controller (SPEC section 7 lets the default change it).

Each low-level step it scores a fixed fan of velocity targets (`directions` headings at the speed cap, the
same at half speed, and a stop) by rolling each out to the last of `exposure_times` through a first-order model of
the shared integrator, and commands the cheapest. The cost of a rollout:

- progress: how much closer to the subgoal its end point is, over what full speed straight at it would gain
  (for a target where the agent stands, a wait, the distance it moves over the full reach);
- exposure: its points that enemies, moved on at their current velocity, would see (sector or ring, line
  of sight through the obstacles), nearer points weighing more; this is what makes it hide: it waits or
  side-steps where the potential field would walk on into a cone;
- obstacles: a squared hinge on the gap below `safe_gap`, and a large cost for contact;
- smoothness: the change from the current velocity.

The potential field (actors/controller.py, the paper's tracker) tests its anticipation term at the agent's
*current* position against predicted enemies and pushes "away" from a seeing enemy, which stalls it inside a
cone; this tracker tests the positions the agent would occupy at the predicted times. Its only state is the
last plan, held for `replan_steps` steps (a shallow copy carries it into a cloned world for the oracle).
Numpy over a dozen rollouts tested at a few times; the exposure test and the clearance, most of the cost,
are compiled (common/geometry.py, actors/policies/_planning.py; bench/world.py has the cost).
"""

from __future__ import annotations

import math

import numpy as np

from actors.policies._planning import Clearance, Dynamics
from actors.world import World
from common.config import TrackerConfig, WorldConfig
from common.geometry import EnemyState, HeadingHypotheses, Obstacles, predicted_seen


class HidingTracker:
    """See the module docstring. `command(world, target)` is the `Tracker` the env calls."""

    def __init__(self, cfg: TrackerConfig | None = None):
        self.cfg = cfg or TrackerConfig()
        self._map: Obstacles | None = None
        self._held: tuple[int, float, float, np.ndarray] | None = None
        """(world step, target x, target y, velocity target) of the last plan."""

    def bind(self, world_cfg: WorldConfig, obstacles: Obstacles) -> None:
        """Lay out what depends only on the map and the world constants (once per episode)."""
        cfg = self.cfg
        self.dynamics = Dynamics.of(world_cfg, cfg.command_limit)
        self.clearance = Clearance(obstacles, world_cfg.bounds)
        self.edges = obstacles.edges
        self.radius = world_cfg.agent_radius
        dt = world_cfg.dt
        # Rollout point k is at time (k + 2) dt (the next position is already fixed by the current velocity).
        steps = max(1, round(max(cfg.exposure_times) / dt) - 1)
        self.times = dt * np.arange(2, steps + 2)
        # Exposure is tested at the rollout points nearest `exposure_times`, contact only over the first
        # `contact_horizon` seconds (where the fan's rollouts still differ little from what will be done).
        self.exposure_index = np.unique(np.clip(np.round(np.asarray(cfg.exposure_times) / dt).astype(int) - 2, 0, steps - 1))
        self.contact_steps = max(1, min(steps, round(cfg.contact_horizon / dt)))
        self.horizon = float(self.times[-1])
        # First-order response of the smoothed velocity to a constant target (an approximation of the bounded
        # inverse smoothing: from rest to the cap in ~5 steps); lag[k] is the share of the old velocity left.
        self.lag = (cfg.response ** np.arange(1, steps + 1))[None, :, None]
        # Nearer predictions are surer (enemy headings drift), so they weigh more.
        w = 1.0 / (1 + self.exposure_index)
        self.time_weights = w / w.sum()
        angles = 2 * np.pi * np.arange(cfg.directions) / cfg.directions
        unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        v_max = world_cfg.v_max
        rings = [v_max * unit] + ([0.5 * v_max * unit] if cfg.half_speed else [])
        self.fan = np.concatenate([*rings, np.zeros((1, 2))])
        self.reach = v_max * dt * (self.contact_steps + 1) + self.radius + cfg.safe_gap
        self.v_max = v_max
        self.dt = dt
        # Rollout time (index + 2) dt is after index + 2 enemy steps (the world turns, then moves).
        self.hypotheses = HeadingHypotheses.after(
            self.exposure_index + 2, cfg.heading_spread, world_cfg.enemy_turn_std, dt
        ) if len(cfg.heading_spread) else None  # fmt: skip
        self._map = obstacles
        # Corners to route around an obstacle in the way: each vertex pushed out from the centroid by the
        # disc and a margin, kept only where the disc fits (inside the walls, outside every obstacle).
        x0, y0, x1, y1 = world_cfg.bounds
        pad = self.radius + cfg.corner_margin
        self.corners = []
        for poly in obstacles.polygons:
            out = poly - poly.mean(axis=0)
            out /= np.maximum(np.hypot(out[:, 0], out[:, 1]), 1e-9)[:, None]
            pts = poly + pad * out
            keep = [
                (x, y) for x, y in pts.tolist()
                if x0 + pad <= x <= x1 - pad and y0 + pad <= y <= y1 - pad and obstacles.distance((x, y)) >= self.radius
            ]  # fmt: skip
            self.corners.append(keep)

    def route(self, position: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Where to steer for `target`: the target itself when the straight line to it is free, else the
        corner of an obstacle in the way that the agent reaches directly and that makes the shortest
        two-leg path (a local planner alone stalls against an obstacle's face). Needs `bind`."""
        px, py = float(position[0]), float(position[1])
        tx, ty = float(target[0]), float(target[1])
        obstacles = self._map
        best, via = math.inf, None
        for i in obstacles.blocking(px, py, tx, ty):
            for cx, cy in self.corners[i]:
                near = math.hypot(cx - px, cy - py)
                d = near + math.hypot(tx - cx, ty - cy)
                # A corner the agent already stands on leads nowhere: go on to the next one.
                if near > self.cfg.corner_margin and d < best and not obstacles.blocked(px, py, cx, cy):
                    best, via = d, (cx, cy)
        return np.asarray(target, dtype=float) if via is None else np.array(via)

    def plan(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        target: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
    ) -> np.ndarray:
        """The velocity target (2,) for the next step. Needs `bind`."""
        return self.plan_many(np.reshape(position, (1, 2)), np.reshape(velocity, (1, 2)), np.reshape(target, (1, 2)),
                              enemies, enemy_velocity)[0]  # fmt: skip

    def plan_many(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        targets: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
    ) -> np.ndarray:
        """`plan` for N agents at once ((N, 2) each, the same enemies): (N, 2) velocity targets. The imagined
        routes (actors/imagination.py) plan for every candidate in one call. Needs `bind`."""
        cfg = self.cfg
        positions = np.asarray(positions, dtype=float)
        velocities = np.asarray(velocities, dtype=float)
        targets = np.asarray(targets, dtype=float)
        N = len(positions)
        to_target = targets - positions
        d0 = np.array([math.hypot(x, y) for x, y in to_target.tolist()])  # math's, as the one-agent plan had
        # The straight-at-the-target velocity joins the fan, slowed to arrive rather than overshoot.
        straight = to_target * (np.minimum(self.v_max, d0 / self.horizon) / np.maximum(d0, 1e-9))[:, None]
        v_targets = np.concatenate([np.broadcast_to(self.fan, (N, *self.fan.shape)), straight[:, None]], axis=1)
        S = v_targets.shape[1]
        start = positions + self.dt * velocities
        v = v_targets[:, :, None, :] + (velocities[:, None] - v_targets)[:, :, None, :] * self.lag  # (N, S, T, 2)
        points = start[:, None, None, :] + self.dt * np.cumsum(v, axis=2)
        end = points[:, :, -1] - targets[:, None]
        gain = d0[:, None] - np.hypot(end[..., 0], end[..., 1])
        reach = self.v_max * self.times[-1]
        # A target where the agent stands (waiting, common.candidates.tracking_target) must not pin it there:
        # moving then costs its distance over the full reach, so the agent stays put unless a cone comes.
        progress = 1.0 - gain / np.where(d0 == 0.0, reach, np.maximum(np.minimum(d0, reach), 1e-3))[:, None]
        ix = self.exposure_index
        seen = (self.seen_chance(points[:, :, ix].reshape(N * S, len(ix), 2), enemies, enemy_velocity) @ self.time_weights).reshape(N, S)
        near = points[:, :, : self.contact_steps]
        gap = self.clearance(near.reshape(N * S, -1, 2), positions, self.reach).reshape(near.shape[:-1]) - self.radius
        hinge = (np.maximum(0.0, 1.0 - gap / cfg.safe_gap) ** 2).sum(axis=2) / gap.shape[2]
        change = v_targets - velocities[:, None]
        cost = (
            cfg.w_progress * progress
            + cfg.w_exposure * seen
            + cfg.w_obstacle * hinge
            + cfg.collision_cost * (gap < 0).any(axis=2)
            + cfg.w_smooth * (change[..., 0] ** 2 + change[..., 1] ** 2)
        )
        return v_targets[np.arange(N), np.argmin(cost, axis=1)]

    def seen_chance(self, points: np.ndarray, enemies: EnemyState, enemy_velocity: np.ndarray) -> np.ndarray:
        """(S, len(exposure_index)): whether each rollout point is predicted seen at its time, or with
        `heading_spread` the chance over the heading hypotheses that any enemy sees it."""
        if self.hypotheses is None:
            times = self.times[self.exposure_index]
            return predicted_seen(points, times, enemies, enemy_velocity, self.edges).astype(float)
        return self.hypotheses.seen_chance(points, enemies, enemy_velocity, self.edges)

    def steer(
        self,
        world_cfg: WorldConfig,
        obstacles: Obstacles,
        step: int,
        position: np.ndarray,
        velocity: np.ndarray,
        target: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
    ) -> np.ndarray:
        """The velocity target toward `target` at low-level step `step`, from plain state (the 2D world and
        the bridge alike: a velocity-controlled robot takes it as it is). Binds itself to a new obstacle set;
        the target is re-planned every `replan_steps` steps, and at once for a new subgoal."""
        if obstacles is not self._map:
            self.bind(world_cfg, obstacles)
            self._held = None
        tx, ty = float(target[0]), float(target[1])
        held = self._held
        if held is None or (tx, ty) != held[1:3] or not 0 <= step - held[0] < self.cfg.replan_steps:
            v = self.plan(position, velocity, self.route(position, target), enemies, enemy_velocity)
            self._held = held = (step, tx, ty, v)
        return held[3]

    def command(self, world: World, target: np.ndarray) -> np.ndarray:
        """The command u toward `target` for this step of `world`: the bounded inverse smoothing of the
        velocity target, through the world's integrator."""
        velocity = world.velocity
        v = self.steer(
            world.cfg, world.obstacles, world.t, world.position, velocity, target, world.enemies, world.enemy_velocity
        )
        return self.dynamics.command(v, velocity)

    __call__ = command
