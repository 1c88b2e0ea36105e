"""The 2D world (SPEC section 1): a pymunk space per episode with walls, convex obstacles, the agent disc and
moving enemies, plus the per-episode metrics of SPEC section 5.

Every method drives the agent through `World.step(u)`: the one integrator v <- sat_vmax(beta v + (1-beta) u)
and the one speed cap, so no baseline gets different dynamics. pymunk integrates positions with the
velocity the contact solver left at the previous step, then solves this step's commanded velocity against
contacts (semi-implicit Euler): a command takes effect on the position one step later. The map (obstacles)
comes from the map seed, enemies and their random walk from the episode seed: (map_seed, episode_seed) fixes
the episode.
"""

from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass

import numpy as np
import pymunk

from common.config import WorldConfig
from common.world_presets import world_for_map
from common.candidates import centroids
from common.geometry import (
    EnemyState,
    Obstacles,
    box_edges,
    seen_by,
    visibility_polygons,
    visibility_union,
)

_AGENT, _OBSTACLE, _WALL = 1, 2, 3


@dataclass(frozen=True)
class WorldMap:
    """A map: convex counter-clockwise obstacle polygons and what is derived from them once."""

    obstacles: tuple[np.ndarray, ...]
    bounds: tuple[float, float, float, float]

    @functools.cached_property
    def centroids(self) -> np.ndarray:
        """(N, 2) area centroids of the obstacles (computed once; treat as read-only)."""
        c = centroids(list(self.obstacles))
        c.flags.writeable = False
        return c


def generate_map(cfg: WorldConfig, map_seed: int) -> WorldMap:
    """Random convex obstacles (SPEC section 1): centre, radius r ~ U, 3 to 5 vertices at sorted angles.

    Vertices on a circle at sorted angles always form a convex polygon. Start and goal stay clear by
    `start_goal_clearance` from every obstacle's circumcircle; obstacles do not overlap each other's
    circumcircles, so no passage is narrower than the agent.
    """
    cfg = world_for_map(cfg, map_seed)
    rng = np.random.default_rng([map_seed, 0x4D4150])
    x0, y0, x1, y1 = cfg.bounds
    count = int(rng.integers(cfg.n_obstacles[0], cfg.n_obstacles[1] + 1))
    keep_clear = np.array([cfg.start, cfg.goal], dtype=float)
    circles: list[tuple[np.ndarray, float]] = []
    polys: list[np.ndarray] = []
    for _ in range(count * 200):
        if len(polys) == count:
            break
        r = rng.uniform(*cfg.obstacle_radius)
        c = np.array([rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r)])
        n = int(rng.integers(cfg.obstacle_vertices[0], cfg.obstacle_vertices[1] + 1))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        if np.min(np.hypot(*(keep_clear - c).T)) < r + cfg.start_goal_clearance:
            continue
        gap = 2 * cfg.agent_radius + 0.2
        if any(np.hypot(*(c - oc)) < r + orad + gap for oc, orad in circles):
            continue
        poly = c + r * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        # Reject slivers (near-collinear vertices): they make degenerate pymunk shapes and centroids.
        area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
        if area < 0.25 * r * r:
            continue
        circles.append((c, r))
        polys.append(poly)
    return WorldMap(tuple(polys), tuple(cfg.bounds))


def enemy_step(cfg: WorldConfig, obstacles: Obstacles, x: float, y: float, heading: float) -> tuple[float, float, float]:
    """One enemy's step (SPEC section 1) from (x, y) along `heading`, already turned by this step's noise:
    repulsion from near obstacles, bounces off the bounds, a turn-around rather than a step into an obstacle;
    (x, y, heading) after it, the heading wrapped to [-pi, pi). The world's enemies and the imagined enemy
    futures (actors/imagination.py) step with it. Plain floats: with at most ~7 enemies this beats
    vectorized numpy on call overhead."""
    x0, y0, x1, y1 = cfg.bounds
    step = cfg.enemy_speed * cfg.dt
    reach = cfg.enemy_obstacle_repulsion
    h = heading
    hit = obstacles.nearest_within((x, y), reach)
    if hit is not None:
        (nx, ny), d = hit
        want = math.atan2(y - ny, x - nx)
        h += (1.0 - max(d, 0.0) / reach) * ((want - h + math.pi) % (2 * math.pi) - math.pi)
    nx, ny = x + step * math.cos(h), y + step * math.sin(h)
    if nx < x0 or nx > x1:  # bounce: mirror the heading's x component
        h, nx = math.pi - h, x
    if ny < y0 or ny > y1:
        h, ny = -h, y
    # Never walk into an obstacle: turn around. Only possible with one within `reach` of the old pose.
    if (hit is not None or step >= reach) and obstacles.contains(nx, ny):
        h, nx, ny = h + math.pi, x, y
    return nx, ny, (h + math.pi) % (2 * math.pi) - math.pi


@dataclass
class StepResult:
    """What one low-level step did."""

    seen: bool
    """An enemy saw the agent after the step."""
    collision: bool
    """The agent touched an obstacle or wall during the step."""
    reached_goal: bool
    truncated: bool
    """The step cap was reached without success."""
    terminated: bool
    """Goal reached, or a collision when `end_on_collision`."""


class World:
    """One episode of the HAVEN world."""

    def __init__(self, cfg: WorldConfig, map_seed: int, episode_seed: int, world_map: WorldMap | None = None):
        self.cfg = cfg = world_for_map(cfg, map_seed)
        """The world this map is built in (under the 'mixed' preset, the map's own tier)."""
        self.map_seed = map_seed
        self.episode_seed = episode_seed
        self.map = world_map if world_map is not None else generate_map(cfg, map_seed)
        self.rng = np.random.default_rng([map_seed, episode_seed, 0x45504953])
        self.goal = np.array(cfg.goal, dtype=float)
        self.obstacles = Obstacles(self.map.obstacles)
        self.obstacle_edges = self.obstacles.edges
        # Rays stop at walls too, so visibility polygons stay inside the workspace.
        self.ray_edges = np.concatenate([self.obstacle_edges, box_edges(cfg.bounds)])
        self._build_space()
        self._xy = (float(cfg.start[0]), float(cfg.start[1]))
        self._spawn_enemies()
        self.velocity = np.zeros(2)
        self.t = 0
        self.done = False
        self.success = False
        self.collided = False
        self.collision_steps = 0
        self.exposure_steps = 0
        self.path_length = 0.0
        self.min_clearance = self.clearance()
        self.trajectory = [self.position]
        """Agent positions (2,) after each step, the start first."""
        self.seeing = self.seen_now()
        """Indices of the enemies that saw the agent after the last step."""
        self.exposed_trace = [len(self.seeing) > 0]
        self.enemy_trace = [(self.enemy_pos, self.enemy_heading)]
        """Enemy (positions (M, 2), headings (M,)) after each step, the spawn first (for renders). References,
        not copies: both arrays are replaced, never changed in place, when the enemies move."""
        self._contact = False

    # -- construction ---------------------------------------------------------------------------
    def _build_space(self) -> None:
        cfg = self.cfg
        self.space = pymunk.Space()
        self.space.iterations = 10
        self.space.collision_slop = 0.01  # default 0.1 m would let the disc sink visibly into obstacles
        static = self.space.static_body
        x0, y0, x1, y1 = cfg.bounds
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for a, b in zip(corners, corners[1:] + corners[:1], strict=True):
            wall = pymunk.Segment(static, a, b, 0.05)
            wall.collision_type, wall.friction, wall.elasticity = _WALL, 0.0, 0.0
            self.space.add(wall)
        for poly in self.map.obstacles:
            shape = pymunk.Poly(static, [tuple(v) for v in np.asarray(poly).tolist()])
            shape.collision_type, shape.friction, shape.elasticity = _OBSTACLE, 0.0, 0.0
            self.space.add(shape)
        self.body = pymunk.Body(1.0, float("inf"))
        self.body.position = tuple(cfg.start)
        self._command = (0.0, 0.0)
        disc = pymunk.Circle(self.body, cfg.agent_radius)
        disc.collision_type, disc.friction, disc.elasticity = _AGENT, 0.0, 0.0
        self.space.add(self.body, disc)
        self._hook_callbacks()

    def _hook_callbacks(self) -> None:
        """Bind the body's velocity function and the contact callback to this World (again after a clone)."""

        # The command enters as the body's velocity *inside* the step, before the contact solver, so
        # contacts correct it; setting body.velocity before step() would push the disc into obstacles.
        def apply_command(body, gravity, damping, dt):
            body.velocity = self._command

        self.body.velocity_func = apply_command

        def touching(arbiter, space, data):  # pre_solve runs every step the shapes stay in contact
            self._contact = True

        self.space.on_collision(_AGENT, None, pre_solve=touching)

    def clone(self, rng: np.random.Generator | None = None) -> "World":
        """An independent copy of this episode as it is now: the pymunk space (contact state included), the
        agent, the enemies, the counters. Stepped with the same commands it stays bit-identical to the
        original; with `rng` its enemies draw their noise from that generator instead of a copy of this
        world's (the oracle's fair lookahead: the present and the dynamics, not the future)."""
        new = copy.copy(self)
        new.space = self.space.copy()
        new.body = next(b for b in new.space.bodies if b.body_type == pymunk.Body.DYNAMIC)
        new._hook_callbacks()
        new.rng = copy.deepcopy(self.rng) if rng is None else rng
        new._enemy_xy = list(self._enemy_xy)
        new.trajectory = list(self.trajectory)
        new.exposed_trace = list(self.exposed_trace)
        return new

    def _spawn_enemies(self) -> None:
        cfg = self.cfg
        rng = self.rng
        m = int(rng.integers(cfg.n_enemies[0], cfg.n_enemies[1] + 1))
        x0, y0, x1, y1 = cfg.bounds
        sx, sy = float(cfg.start[0]), float(cfg.start[1])
        pos: list[tuple[float, float]] = []
        while len(pos) < m:
            x, y = float(rng.uniform(x0 + 0.5, x1 - 0.5)), float(rng.uniform(y0 + 0.5, y1 - 0.5))
            if math.hypot(x - sx, y - sy) < cfg.enemy_spawn_clearance or self.obstacles.distance((x, y)) < 0.5:
                continue
            pos.append((x, y))
        self._enemy_xy = pos
        self.enemy_heading = rng.uniform(-np.pi, np.pi, m)
        self.enemy_aperture = np.deg2rad(cfg.fov_aperture_deg) + rng.uniform(
            -cfg.fov_aperture_jitter, cfg.fov_aperture_jitter, m
        )
        self._enemies_changed()

    def _enemies_changed(self) -> None:
        """Drop what was derived from the enemies' previous poses (rebuilt lazily, once per step)."""
        self.enemy_pos = np.array(self._enemy_xy, dtype=float).reshape(-1, 2)
        self._enemy_state: EnemyState | None = None
        self._enemy_vel: np.ndarray | None = None
        self._vis_polys: list | None = None
        self._vis_union = None

    # -- queries ---------------------------------------------------------------------------------
    @property
    def position(self) -> np.ndarray:
        """The agent's centre (2,), a fresh array."""
        return np.array(self._xy)

    @property
    def xy(self) -> tuple[float, float]:
        """The agent's centre as plain floats (cheaper than `position` in per-step loops)."""
        return self._xy

    @property
    def enemies(self) -> EnemyState:
        """The enemies now (one snapshot per step, shared by every caller: treat it as read-only)."""
        if self._enemy_state is None:
            cfg = self.cfg
            self._enemy_state = EnemyState(
                self.enemy_pos.copy(), self.enemy_heading.copy(), self.enemy_aperture, cfg.fov_range, cfg.ring_range
            )
        return self._enemy_state

    @property
    def enemy_velocity(self) -> np.ndarray:
        """(M, 2) enemy velocities now (shared per step like `enemies`)."""
        if self._enemy_vel is None:
            cos_h, sin_h, _ = self.enemies.trig
            self._enemy_vel = self.cfg.enemy_speed * np.array([cos_h, sin_h]).T.reshape(-1, 2)
        return self._enemy_vel

    def clearance(self) -> float:
        """Distance from the agent's surface to the nearest obstacle (walls are bounds, not obstacles)."""
        return self.obstacles.distance(self._xy) - self.cfg.agent_radius

    def seen_now(self) -> np.ndarray:
        """Indices of the enemies that see the agent now."""
        return np.flatnonzero(seen_by(np.array([self._xy]), self.enemies, self.obstacles)[0])

    def visibility_polygons(self) -> list:
        """One visibility polygon per enemy (shapely), built at most once per step."""
        if self._vis_polys is None:
            self._vis_polys = visibility_polygons(self.enemies, self.ray_edges, self.cfg.n_rays)
        return self._vis_polys

    def visibility(self):
        """(per-enemy visibility polygons, their prepared union), each built at most once per step.

        The union costs more than the polygons; point tests can take the polygon list instead
        (`common.geometry.points_in` accepts either).
        """
        polys = self.visibility_polygons()
        if self._vis_union is None:
            self._vis_union = visibility_union(polys)
        return polys, self._vis_union

    # -- dynamics ----------------------------------------------------------------------------------
    def step(self, u: np.ndarray) -> StepResult:
        """Advance one dt: smooth and cap the command, move the agent (pymunk) and the enemies."""
        if self.done:
            raise RuntimeError("episode is over; make a new World")
        cfg = self.cfg
        try:
            arr = np.asarray(u, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (2,) or not all(math.isfinite(c) for c in arr.tolist()):
            raise ValueError(f"command must be 2 finite numbers, got {u!r}")
        ux, uy = arr.tolist()
        beta = cfg.smoothing
        vx, vy = self.velocity.tolist()
        vx, vy = beta * vx + (1 - beta) * ux, beta * vy + (1 - beta) * uy
        speed = math.hypot(vx, vy)
        if speed > cfg.v_max:
            vx, vy = vx * (cfg.v_max / speed), vy * (cfg.v_max / speed)
        bx, by = self._xy
        self._contact = False
        self._command = (vx, vy)
        self.space.step(cfg.dt)
        p = self.body.position
        self._xy = ax, ay = p.x, p.y
        # Contacts can only slow the disc down; the state velocity is what it really did, still capped.
        v = self.body.velocity
        vx, vy = v.x, v.y
        speed = math.hypot(vx, vy)
        if speed > cfg.v_max:
            vx, vy = vx * (cfg.v_max / speed), vy * (cfg.v_max / speed)
        self.velocity = np.array([vx, vy])
        self._move_enemies()
        self.t += 1

        self.seeing = self.seen_now()
        seen = len(self.seeing) > 0
        collision = self._contact
        self.path_length += math.hypot(ax - bx, ay - by)
        self.exposure_steps += seen
        self.collision_steps += collision
        self.collided |= collision
        self.min_clearance = min(self.min_clearance, self.clearance())
        self.trajectory.append(np.array(self._xy))
        self.exposed_trace.append(seen)
        self.enemy_trace.append((self.enemy_pos, self.enemy_heading))
        gx, gy = self.cfg.goal
        reached = math.hypot(ax - gx, ay - gy) <= cfg.goal_radius
        self.success |= reached
        terminated = reached or (collision and cfg.end_on_collision)
        truncated = not terminated and self.t >= cfg.max_steps
        self.done = terminated or truncated
        return StepResult(seen, collision, reached, truncated, terminated)

    def _move_enemies(self) -> None:
        """Each enemy turned by its noise draw, then `enemy_step`."""
        cfg, obstacles = self.cfg, self.obstacles
        noise = self.rng.normal(0.0, cfg.enemy_turn_std, len(self._enemy_xy)).tolist()
        headings = self.enemy_heading.tolist()
        for i, (x, y) in enumerate(self._enemy_xy):
            *xy, headings[i] = enemy_step(cfg, obstacles, x, y, headings[i] + noise[i])
            self._enemy_xy[i] = tuple(xy)
        self.enemy_heading = np.array(headings)
        self._enemies_changed()

    # -- metrics ----------------------------------------------------------------------------------
    def metrics(self) -> dict[str, float]:
        """Per-episode metrics of SPEC section 5 (time_to_goal is NaN unless the episode succeeded)."""
        cfg = self.cfg
        elapsed = self.t * cfg.dt
        exposure = self.exposure_steps * cfg.dt
        return {
            "success": float(self.success),
            "collision": float(self.collided),
            "collision_steps": float(self.collision_steps),
            "path_length": self.path_length,
            "time_to_goal": elapsed if self.success else math.nan,
            "exposure": exposure,
            "exposure_fraction": exposure / elapsed if elapsed > 0 else 0.0,
            "min_clearance": self.min_clearance,
            "steps": float(self.t),
        }
