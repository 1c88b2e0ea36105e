"""What the classical baselines (VFH+, DWA, greedy, MPPI) plan with: the world's integrator and its inverse,
clearance to obstacles and walls, and exposure to (predicted) enemy fields of view.

Every method drives the same integrator (SPEC section 1), v <- sat_vmax(beta v + (1 - beta) u), and pymunk moves
the agent with the velocity it had *before* the step: p_{t+1} = p_t + dt v_t, v_{t+1} = f(v_t, u_t). A policy
that wants velocity v* next step can send the inverse u = (v* - beta v) / (1 - beta). Unbounded, that inverse
would undo the smoothing altogether (one step from rest to v_max), so every baseline bounds its command,
|u| <= u_max: the velocities reachable in one step are then the disc of radius (1 - beta) u_max around beta v,
which is the acceleration limit the smoothing implies. The default u_max = 2 v_max is what the potential-field
controller's attraction term uses (actors/controller.py), so the baselines accelerate like HAVEN does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from common.config import WorldConfig
from common.geometry import Obstacles

#: Half thickness of the world's wall segments (actors/world.py builds them with radius 0.05 m).
WALL_RADIUS = 0.05


def inverse_smoothing(v_target: np.ndarray, velocity: np.ndarray, beta: float) -> np.ndarray:
    """The command u that makes the integrator's next velocity exactly v_target (before the speed cap)."""
    return (np.asarray(v_target, dtype=float) - beta * np.asarray(velocity, dtype=float)) / (1.0 - beta)


@dataclass(frozen=True)
class Dynamics:
    """The shared integrator with a command bound, vectorized over any leading axes of (..., 2) arrays."""

    dt: float
    beta: float
    v_max: float
    u_max: float

    @classmethod
    def of(cls, cfg: WorldConfig, command_limit: float = 2.0) -> "Dynamics":
        """The world's integrator with |u| <= command_limit * v_max."""
        if command_limit <= 0:
            raise ValueError(f"command_limit must be positive, got {command_limit}")
        return cls(cfg.dt, cfg.smoothing, cfg.v_max, command_limit * cfg.v_max)

    @property
    def reach(self) -> float:
        """Radius (m/s) of the disc of velocities reachable in one step around beta v."""
        return (1.0 - self.beta) * self.u_max

    def cap(self, v: np.ndarray) -> np.ndarray:
        """sat_vmax: scale velocities longer than v_max back onto the cap."""
        speed = np.hypot(v[..., 0], v[..., 1])[..., None]
        return np.where(speed > self.v_max, v * (self.v_max / np.maximum(speed, 1e-12)), v)

    def step(self, velocity: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The world's velocity update for command u."""
        return self.cap(self.beta * np.asarray(velocity, dtype=float) + (1.0 - self.beta) * np.asarray(u, dtype=float))

    def reachable(self, v_target: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The velocity nearest v_target that one bounded command reaches from `velocity` (then capped)."""
        centre = self.beta * np.asarray(velocity, dtype=float)
        d = np.asarray(v_target, dtype=float) - centre
        n = np.hypot(d[..., 0], d[..., 1])[..., None]
        scale = np.minimum(1.0, self.reach / np.maximum(n, 1e-12))
        return self.cap(centre + d * scale)

    def command(self, v_target: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The bounded command toward v_target: inverse smoothing of the nearest reachable velocity."""
        return inverse_smoothing(self.reachable(v_target, velocity), velocity, self.beta)

    def rollout(
        self, position: np.ndarray, velocity: np.ndarray, v_targets: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (K, T, 2) when each of K sequences of T velocity targets is tracked with
        bounded commands. positions[:, k] is the position at time (k + 2) dt: the first one command k moves
        (the next position, p + dt v, is already fixed by the current velocity)."""
        K, T = v_targets.shape[:2]
        v = np.broadcast_to(np.asarray(velocity, dtype=float), (K, 2))
        p = np.broadcast_to(np.asarray(position, dtype=float) + self.dt * np.asarray(velocity, dtype=float), (K, 2))
        positions = np.empty((K, T, 2))
        velocities = np.empty((K, T, 2))
        for k in range(T):
            v = self.reachable(v_targets[:, k], v)
            p = p + self.dt * v
            positions[:, k] = p
            velocities[:, k] = v
        return positions, velocities

    def braking_distance(self, speed: np.ndarray) -> np.ndarray:
        """Distance covered from velocity `speed` (already reached) until full braking stops the agent.

        Braking gives s_{k+1} = beta s_k - reach, i.e. s_k = beta^k (s_0 + c) - c with c = reach / (1 - beta);
        the agent moves dt s_k for each of the n steps with s_k > 0 (closed form, no loop over steps).
        """
        s = np.maximum(np.asarray(speed, dtype=float), 0.0)
        if not math.isfinite(self.reach):
            return self.dt * s
        c = self.reach / (1.0 - self.beta)
        n = np.where(s > 0, np.ceil(np.log(c / (s + c)) / math.log(self.beta)), 0.0)
        return self.dt * ((s + c) * (1.0 - self.beta**n) / (1.0 - self.beta) - c * n)

    def turn_per_step(self, speed: float) -> float:
        """Largest heading change (rad) one step can make while keeping `speed`: the rotated velocity must lie
        in the reachable disc, |s e^{i phi} - beta s| <= reach."""
        if speed <= 1e-9:
            return math.pi
        c = (1.0 + self.beta**2 - (self.reach / speed) ** 2) / (2.0 * self.beta)
        return math.acos(min(1.0, max(-1.0, c)))


class Clearance:
    """Signed distance from points to the nearest obstacle or wall surface (negative inside an obstacle).

    `Obstacles.signed_distance` tests every point against every edge of the map (2 to 5 ms for a DWA's
    ~800 rollout points on this machine); a planner only needs the obstacles near the agent, so this
    evaluates just the obstacles whose circumcircle comes within `reach` of a centre, in the same way (nearest
    point on each edge, convex inside test), compiled (`_clearance`). Walls count too: the agent collides with
    them as with obstacles.
    """

    def __init__(self, obstacles: Obstacles, bounds: tuple[float, float, float, float]):
        self.bounds = tuple(float(b) for b in bounds)
        polys = obstacles.polygons
        self._centre = np.array([p.mean(axis=0) for p in polys]).reshape(-1, 2)
        self._radius = np.array([np.hypot(*(p - p.mean(axis=0)).T).max() for p in polys])
        edges = obstacles.edges
        self._ax, self._ay = edges[:, 0, 0].copy(), edges[:, 0, 1].copy()
        self._ex, self._ey = edges[:, 1, 0] - self._ax, edges[:, 1, 1] - self._ay
        self._ee = np.maximum(self._ex**2 + self._ey**2, 1e-12)
        self._starts = np.cumsum([0] + [len(p) for p in polys])  # polygon o's edges: [starts[o], starts[o + 1])

    def walls(self, points: np.ndarray) -> np.ndarray:
        """(P,) distance from each point to the nearest wall surface."""
        x0, y0, x1, y1 = self.bounds
        x, y = points[..., 0], points[..., 1]
        return np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y)) - WALL_RADIUS

    def __call__(self, points: np.ndarray, centre: np.ndarray | None = None, reach: float = math.inf) -> np.ndarray:
        """Signed clearance of points (..., 2); obstacles farther than `reach` from `centre` (one (2,), or
        every one of (N, 2)) are ignored."""
        points = np.asarray(points, dtype=float)
        pts = np.ascontiguousarray(points.reshape(-1, 2))
        near = np.ones(len(self._centre), dtype=bool)
        if centre is not None and math.isfinite(reach):
            centres = np.asarray(centre, dtype=float).reshape(-1, 1, 2)
            gaps = np.hypot(*np.moveaxis(self._centre[None] - centres, -1, 0)) - self._radius
            near = (gaps <= reach).any(axis=0)
        return _clearance(
            pts, *self.bounds, WALL_RADIUS, near, self._starts, self._ax, self._ay, self._ex, self._ey, self._ee
        ).reshape(points.shape[:-1])


@numba.njit(cache=True)
def _clearance(pts, x0, y0, x1, y1, wall_radius, near, starts, ax, ay, ex, ey, ee):
    """`Clearance.__call__` on prepared arrays: the nearer of the walls and the near obstacles' edges (nearest
    point on each edge), negative when inside one (left of or on every edge of a counter-clockwise convex
    polygon). Compiled because the hiding tracker asks every other step for a few dozen points, where numpy
    spent its time on call overhead; the formulas are those of the vectorized version it replaced, in the
    same order, so its decisions did not change."""
    out = np.empty(pts.shape[0])
    for p in range(pts.shape[0]):
        x, y = pts[p, 0], pts[p, 1]
        wall = min(min(x - x0, x1 - x), min(y - y0, y1 - y)) - wall_radius
        dist, inside, any_near = math.inf, False, False
        for o in range(len(starts) - 1):
            if not near[o]:
                continue
            any_near = True
            left = True
            for i in range(starts[o], starts[o + 1]):
                rx, ry = x - ax[i], y - ay[i]
                t = min(max((rx * ex[i] + ry * ey[i]) / ee[i], 0.0), 1.0)
                dist = min(dist, math.hypot(rx - t * ex[i], ry - t * ey[i]))
                left = left and ex[i] * ry - ey[i] * rx >= 0
            inside = inside or left
        out[p] = min(wall, -dist if inside else dist) if any_near else wall
    return out


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def heading_of(velocity: np.ndarray, position: np.ndarray, goal: np.ndarray, at_rest: float = 0.05) -> float:
    """The agent's heading: its velocity direction, or the goal direction when it (nearly) stands still."""
    if math.hypot(velocity[0], velocity[1]) > at_rest:
        return math.atan2(velocity[1], velocity[0])
    return math.atan2(goal[1] - position[1], goal[0] - position[0])
