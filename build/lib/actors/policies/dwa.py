"""DWA (FoV-limited), paper section V-C: Fox, Burgard & Thrun's Dynamic Window Approach (IEEE RAM 1997) over
unicycle velocities (v, omega), with an enemy-exposure cost on the rolled-out arcs.

The agent is holonomic, so the unicycle heading is taken from its velocity direction (the goal direction at
rest). Each step:
1. `dynamic_window`: a grid of (v, omega) whose first-step velocity v e^{i(theta + omega dt)} the bounded
   command can reach (`Dynamics.reachable`: the disc of radius (1 - beta) u_max around beta v; the smoothing's
   acceleration limit). There is no angular-velocity state to centre a window on: the smoothed velocity can
   turn by any angle its disc allows, so omega spans what that angle permits over one dt, capped at
   `max_turn_rate`.
2. `arc_rollouts`: every (v, omega) rolled out over `horizon` seconds at once (samples x steps in numpy), on
   the world's Euler update, after the step already fixed by the current velocity.
3. `admissible`: Fox's condition, the arc's free length before the first point whose disc touches an
   obstacle or wall must cover the braking distance of v under full braking with the same integrator.
4. The cost J = w_h heading + w_c clearance + w_v speed + w_e exposure, each term in [0, 1] (Fox maximize
   the mirror image, heading + dist + velocity; each term is a pure function below), over the admissible
   samples. Exposure is the fraction of rollout points seen by enemies moved on at their current velocity.
The first velocity of the cheapest arc becomes the command through the inverse smoothing. With no admissible
sample the agent brakes.
"""

from __future__ import annotations

import math

import numpy as np

from actors.policies._planning import Clearance, Dynamics, heading_of, wrap
from actors.world import World
from common.geometry import EnemyState, predicted_seen


def dynamic_window(
    velocity: np.ndarray, heading: float, dynamics: Dynamics, n_speeds: int, n_turns: int, max_turn_rate: float
) -> tuple[np.ndarray, np.ndarray]:
    """(v, omega) samples (S,) each whose first-step velocity is reachable from `velocity` in one step."""
    speed = math.hypot(*velocity)
    beta, reach = dynamics.beta, dynamics.reach
    lo, hi = max(0.0, beta * speed - reach), min(dynamics.v_max, beta * speed + reach)
    turn = math.pi if reach >= beta * speed else math.asin(reach / (beta * speed))
    omega_lim = min(max_turn_rate, turn / dynamics.dt)
    v, w = np.meshgrid(np.linspace(lo, hi, n_speeds), np.linspace(-omega_lim, omega_lim, n_turns), indexing="ij")
    v, w = v.ravel(), w.ravel()
    first = v[:, None] * np.stack([np.cos(heading + w * dynamics.dt), np.sin(heading + w * dynamics.dt)], axis=1)
    ok = np.hypot(*(first - beta * np.asarray(velocity)).T) <= reach + 1e-9
    return v[ok], w[ok]


def arc_rollouts(
    position: np.ndarray,
    velocity: np.ndarray,
    heading: float,
    speeds: np.ndarray,
    turn_rates: np.ndarray,
    dt: float,
    steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Positions (S, T, 2) and headings (S, T) of unicycle arcs; positions[:, k] is at time (k + 2) dt, after
    the step the current velocity already fixes, like `Dynamics.rollout`."""
    headings = heading + turn_rates[:, None] * dt * np.arange(1, steps + 1)[None]  # (S, T)
    step_x = dt * speeds[:, None] * np.cos(headings)
    step_y = dt * speeds[:, None] * np.sin(headings)
    start = np.asarray(position, dtype=float) + dt * np.asarray(velocity, dtype=float)
    positions = np.stack([start[0] + np.cumsum(step_x, axis=1), start[1] + np.cumsum(step_y, axis=1)], axis=-1)
    return positions, headings


def admissible(
    surface_clearance: np.ndarray, speeds: np.ndarray, dynamics: Dynamics, current: float = 0.0
) -> np.ndarray:
    """(S,) bool: the arc's free length (up to the last point before the first collision) covers the braking
    distance of its speed. surface_clearance (S, T): gap between the agent's disc and the nearest obstacle or
    wall at each rollout point. A point collides below zero gap, or, when the agent already starts inside
    the margin (`current` < 0), only deeper than it is now, so that arcs leaving the margin stay admissible."""
    S, T = surface_clearance.shape
    hits = surface_clearance < min(0.0, current)
    first = np.where(hits.any(axis=1), np.argmax(hits, axis=1), T)
    free = np.where(first < T, speeds * dynamics.dt * first, np.inf)
    return dynamics.braking_distance(speeds) <= free + 1e-9


def heading_cost(end_positions: np.ndarray, end_headings: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(S,) in [0, 1]: the angle between each arc's final heading and the goal seen from its end, over pi."""
    to_goal = np.arctan2(goal[1] - end_positions[:, 1], goal[0] - end_positions[:, 0])
    return np.abs(wrap(to_goal - end_headings)) / np.pi


def clearance_cost(min_clearance: np.ndarray, cap: float) -> np.ndarray:
    """(S,) in [0, 1]: 1 at contact, falling linearly to 0 at `cap` m of clearance."""
    return 1.0 - np.clip(min_clearance, 0.0, cap) / cap


def speed_cost(speeds: np.ndarray, v_max: float) -> np.ndarray:
    """(S,) in [0, 1]: 1 standing still, 0 at the speed cap."""
    return 1.0 - np.clip(speeds / v_max, 0.0, 1.0)


def exposure_cost(seen: np.ndarray) -> np.ndarray:
    """(S,) in [0, 1]: the fraction of each rollout's points that enemies see."""
    return seen.mean(axis=1)


class DWAPolicy:
    """The Dynamic Window Approach toward the goal with an exposure cost; see the module docstring."""

    def __init__(
        self,
        n_speeds: int = 7,
        n_turns: int = 15,
        horizon: float = 1.5,
        heading_time: float = 0.5,
        max_turn_rate: float = 2.0,
        w_heading: float = 1.0,
        w_clearance: float = 1.0,
        w_speed: float = 1.0,
        w_exposure: float = 1.0,
        clearance_cap: float = 0.5,
        safety_margin: float = 0.05,
        command_limit: float = 2.0,
    ):
        """
        Args:
            n_speeds, n_turns: grid of the dynamic window (speeds x turn rates, before the reachability test).
            horizon: rollout length (s); Fox et al. simulate the arcs for a few seconds.
            heading_time: the heading term is measured this far (s) into each arc; Fox et al. take the pose
                after the next interval plus braking, so turning away from an obstacle is not punished for
                the whole horizon.
            max_turn_rate: |omega| cap (rad/s) of the unicycle model.
            w_heading, w_clearance, w_speed, w_exposure: weights of the four cost terms (each in [0, 1]).
            clearance_cap: clearance (m) beyond which an arc counts as fully clear.
            safety_margin: extra gap (m) beyond the agent radius that counts as a collision in rollouts.
            command_limit: |u| bound as a multiple of v_max (see actors.policies._planning).
        """
        if n_speeds < 2 or n_turns < 1 or horizon <= 0 or clearance_cap <= 0 or max_turn_rate < 0:
            raise ValueError("need n_speeds >= 2, n_turns >= 1, horizon and clearance_cap > 0, max_turn_rate >= 0")
        self.n_speeds, self.n_turns = n_speeds, n_turns
        self.horizon = horizon
        self.heading_time = heading_time
        self.max_turn_rate = max_turn_rate
        self.weights = np.array([w_heading, w_clearance, w_speed, w_exposure])
        self.clearance_cap = clearance_cap
        self.safety_margin = safety_margin
        self.command_limit = command_limit

    def reset(self, world: World) -> None:
        """Bind the planner to the world's integrator, map and time step."""
        self.dynamics = Dynamics.of(world.cfg, self.command_limit)
        self.clearance = Clearance(world.obstacles, world.cfg.bounds)
        self.steps = max(1, round(self.horizon / world.cfg.dt))
        self.times = world.cfg.dt * np.arange(2, self.steps + 2)
        self.heading_index = int(np.clip(round(self.heading_time / world.cfg.dt) - 2, 0, self.steps - 1))
        self.radius = world.cfg.agent_radius + self.safety_margin
        # Rollouts never leave this disc; farther obstacles cannot matter to the clearance term.
        self.reach = self.dynamics.v_max * world.cfg.dt * (self.steps + 1) + self.radius + self.clearance_cap

    def plan(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        goal: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
        occluders: np.ndarray,
    ) -> np.ndarray:
        """The velocity target (2,) for the next step: the first velocity of the cheapest admissible arc, or
        a stop when none is admissible. Needs `reset` for the map."""
        dyn = self.dynamics
        heading = heading_of(velocity, position, goal)
        speeds, turns = dynamic_window(velocity, heading, dyn, self.n_speeds, self.n_turns, self.max_turn_rate)
        positions, headings = arc_rollouts(position, velocity, heading, speeds, turns, dyn.dt, self.steps)
        gap = self.clearance(positions, position, self.reach) - self.radius
        # The next position is already fixed by the current velocity; no arc can do better than it.
        now = float(self.clearance((np.asarray(position) + dyn.dt * np.asarray(velocity))[None])[0]) - self.radius
        ok = admissible(gap, speeds, dyn, now)
        if not ok.any():
            return np.zeros(2)
        speeds, turns, positions, headings, gap = speeds[ok], turns[ok], positions[ok], headings[ok], gap[ok]
        h = self.heading_index
        seen = predicted_seen(positions, self.times, enemies, enemy_velocity, occluders)
        terms = np.stack(
            [
                heading_cost(positions[:, h], headings[:, h], goal),
                clearance_cost(gap.min(axis=1), self.clearance_cap),
                speed_cost(speeds, dyn.v_max),
                exposure_cost(seen),
            ]
        )
        best = int(np.argmin(self.weights @ terms))
        angle = heading + turns[best] * dyn.dt
        return speeds[best] * np.array([math.cos(angle), math.sin(angle)])

    def command(self, world: World) -> np.ndarray:
        """The command that realizes `plan`'s velocity target."""
        vel = world.velocity
        target = self.plan(world.position, vel, world.goal, world.enemies, world.enemy_velocity, world.obstacle_edges)
        return self.dynamics.command(target, vel)
