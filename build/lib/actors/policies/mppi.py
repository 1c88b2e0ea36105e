"""MPPI tracker (Williams et al., information-theoretic MPC, ICRA 2017 and T-RO 2018) on the shared integrator.

`MPPITracker.command(world, target)` drives toward any target (LSTM HL + MPC tracks its subgoals with it; it is
also a `Tracker` for `actors.env.HavenNavEnv` by being callable); `MPPIPolicy` tracks the goal as a low-level
baseline. Each call:
1. shifts the previous mean one step (warm start; the first call starts from v_max straight at the target),
2. samples K sequences of T velocity targets around the mean (Gaussian, projected onto |v| <= v_max),
3. rolls each out with `Dynamics.rollout`: bounded inverse-smoothing commands through the world's integrator,
4. costs each rollout: mean distance to the target plus a terminal distance, the angle between the
   rollout's velocity and the target direction, enemy exposure (rollout
   points seen by enemies moved on at their current velocity), obstacle proximity (a squared hinge on the
   gap below `safe_gap`, plus `collision_cost` for any contact), and smoothness (squared changes of the
   velocity target, the first against the current velocity),
5. averages the perturbations with weights exp(-(S - min S) / lambda) (`mppi_update`),
repeated `n_iterations` times; the first velocity target of the mean becomes the command.
The controls are velocity targets rather than raw commands u: the smoothing makes u's effect over a 5-step
horizon small and lagged, while a velocity target maps to u by the same inverse smoothing the other
baselines use, so the noise scale reads in m/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from actors.policies._planning import Clearance, Dynamics
from actors.world import World
from common.geometry import EnemyState, predicted_seen


def clip_speed(v: np.ndarray, v_max: float) -> np.ndarray:
    """Scale vectors (..., 2) longer than v_max onto the cap."""
    n = np.hypot(v[..., 0], v[..., 1])[..., None]
    return np.where(n > v_max, v * (v_max / np.maximum(n, 1e-12)), v)


def mppi_update(
    mean: np.ndarray,
    cost: Callable[[np.ndarray], np.ndarray],
    rng: np.random.Generator,
    n_samples: int,
    noise_std: float,
    temperature: float,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One MPPI iteration: the new mean (T, D) and the sample costs (K,).

    `cost` maps samples (K, T, D) to costs (K,); `project` (optional) maps samples onto the feasible set
    before they are costed. Sample 0 is the mean itself, so the update never forgets the incumbent.
    """
    if temperature <= 0 or n_samples < 2:
        raise ValueError("need temperature > 0 and n_samples >= 2")
    samples = mean[None] + rng.normal(0.0, noise_std, (n_samples, *mean.shape))
    samples[0] = mean
    if project is not None:
        samples = project(samples)
    costs = np.asarray(cost(samples), dtype=float)
    finite = np.isfinite(costs)
    if not finite.any():
        return mean, costs
    weights = np.where(finite, np.exp(-(np.where(finite, costs, 0.0) - costs[finite].min()) / temperature), 0.0)
    weights /= weights.sum()
    return np.tensordot(weights, samples, axes=1), costs


class MPPITracker:
    """Model-predictive path integral control toward a target; see the module docstring."""

    def __init__(
        self,
        n_samples: int = 64,
        horizon_steps: int = 5,
        n_iterations: int = 3,
        noise_std: float = 0.5,
        temperature: float = 0.03,
        w_goal: float = 1.0,
        w_terminal: float = 1.0,
        w_heading: float = 0.5,
        w_exposure: float = 10.0,
        w_obstacle: float = 4.0,
        collision_cost: float = 10.0,
        safe_gap: float = 0.3,
        w_smooth: float = 0.1,
        command_limit: float = 2.0,
        seed: int = 0,
    ):
        """
        Args:
            n_samples: K, sampled velocity-target sequences per iteration.
            horizon_steps: T, steps of dt per sequence.
            n_iterations: MPPI updates per command.
            noise_std: standard deviation of the velocity-target perturbations (m/s).
            temperature: lambda of the exponentiated-cost weights (cost units).
            w_goal: weight of the mean distance (m) from the rollout to the target.
            w_terminal: weight of the final rollout point's distance to the target.
            w_heading: weight of the mean angle (over pi) between each rollout velocity and the direction to
                the target. Distance costs are flat to first order across the target direction, so without
                this term the mean random-walks sideways (nav2's MPPI controller has a path-angle critic for this).
            w_exposure: weight of the fraction of rollout points seen by (predicted) enemies.
            w_obstacle: weight of the mean squared hinge max(0, 1 - gap / safe_gap)^2.
            collision_cost: added once for a rollout whose disc touches an obstacle or wall.
            safe_gap: gap (m) between the agent's disc and obstacles below which proximity costs.
            w_smooth: weight of the summed squared velocity-target changes ((m/s)^2).
            command_limit: |u| bound as a multiple of v_max (see actors.policies._planning).
            seed: base of the sampling generator (combined with the episode's seeds at reset).
        """
        if horizon_steps < 1 or n_iterations < 1 or n_samples < 2:
            raise ValueError("need horizon_steps >= 1, n_iterations >= 1 and n_samples >= 2")
        if noise_std <= 0 or temperature <= 0 or safe_gap <= 0:
            raise ValueError("need noise_std, temperature and safe_gap > 0")
        self.n_samples = n_samples
        self.horizon_steps = horizon_steps
        self.n_iterations = n_iterations
        self.noise_std = noise_std
        self.temperature = temperature
        self.w_goal, self.w_terminal, self.w_heading, self.w_exposure = w_goal, w_terminal, w_heading, w_exposure
        self.w_obstacle, self.collision_cost, self.safe_gap = w_obstacle, collision_cost, safe_gap
        self.w_smooth = w_smooth
        self.command_limit = command_limit
        self.seed = seed
        self._world: World | None = None

    @property
    def world(self) -> World | None:
        """The world the tracker last drove (None before its first command or reset)."""
        return self._world

    def reset(self, world: World) -> None:
        """Start of an episode; `command` also calls it by itself when handed a new world."""
        self._world = world
        self.dynamics = Dynamics.of(world.cfg, self.command_limit)
        self.clearance = Clearance(world.obstacles, world.cfg.bounds)
        self.rng = np.random.default_rng([self.seed, world.map_seed, world.episode_seed])
        T = self.horizon_steps
        self.times = world.cfg.dt * np.arange(2, T + 2)
        self.radius = world.cfg.agent_radius
        self.reach = self.dynamics.v_max * world.cfg.dt * (T + 1) + self.radius + self.safe_gap
        self.mean: np.ndarray | None = None

    def rollout_cost(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        target: np.ndarray,
        samples: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
        occluders: np.ndarray,
    ) -> np.ndarray:
        """(K,) cost of velocity-target sequences (K, T, 2) from (position, velocity). Needs `reset`."""
        positions, velocities = self.dynamics.rollout(position, velocity, samples)
        to_target = target - positions
        dist = np.hypot(to_target[..., 0], to_target[..., 1])  # (K, T)
        speed = np.hypot(velocities[..., 0], velocities[..., 1])
        cos = (to_target * velocities).sum(axis=-1) / np.maximum(dist * speed, 1e-9)
        off_course = np.where(speed > 1e-6, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0) / np.pi
        gap = self.clearance(positions, position, self.reach) - self.radius
        seen = predicted_seen(positions, self.times, enemies, enemy_velocity, occluders)
        start = np.broadcast_to(np.asarray(velocity, dtype=float), (len(samples), 1, 2))
        change = np.diff(np.concatenate([start, samples], axis=1), axis=1)
        return (
            self.w_goal * dist.mean(axis=1)
            + self.w_terminal * dist[:, -1]
            + self.w_heading * off_course.mean(axis=1)
            + self.w_exposure * seen.mean(axis=1)
            + self.w_obstacle * (np.maximum(0.0, 1.0 - gap / self.safe_gap) ** 2).mean(axis=1)
            + self.collision_cost * (gap < 0).any(axis=1)
            + self.w_smooth * (change**2).sum(axis=(1, 2))
        )

    def plan(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        target: np.ndarray,
        enemies: EnemyState,
        enemy_velocity: np.ndarray,
        occluders: np.ndarray,
    ) -> np.ndarray:
        """Update the warm-started mean and return its first velocity target (2,). Needs `reset`."""
        target = np.asarray(target, dtype=float)
        v_max = self.dynamics.v_max
        if self.mean is None:
            d = target - position
            n = math.hypot(*d)
            self.mean = np.tile(v_max * d / n if n > 1e-9 else np.zeros(2), (self.horizon_steps, 1))
        else:
            self.mean = np.concatenate([self.mean[1:], self.mean[-1:]])

        def cost(samples: np.ndarray) -> np.ndarray:
            return self.rollout_cost(position, velocity, target, samples, enemies, enemy_velocity, occluders)

        for _ in range(self.n_iterations):
            self.mean, _ = mppi_update(
                self.mean, cost, self.rng, self.n_samples, self.noise_std, self.temperature,
                lambda s: clip_speed(s, v_max),
            )  # fmt: skip
        return self.mean[0]

    def command(self, world: World, target: np.ndarray) -> np.ndarray:
        """The command u toward `target` for this step (resets itself on a new world)."""
        if world is not self._world:
            self.reset(world)
        vel = world.velocity
        v = self.plan(world.position, vel, target, world.enemies, world.enemy_velocity, world.obstacle_edges)
        return self.dynamics.command(v, vel)

    __call__ = command


class MPPIPolicy:
    """The MPPI tracker aimed at the goal at every step (a low-level baseline); kwargs go to MPPITracker."""

    def __init__(self, **tracker_kwargs):
        self.tracker = MPPITracker(**tracker_kwargs)

    def reset(self, world: World) -> None:
        """Start of an episode."""
        self.tracker.reset(world)

    def command(self, world: World) -> np.ndarray:
        """The tracker's command toward the goal."""
        return self.tracker.command(world, world.goal)
