"""VFH+ (FoV-limited), paper section V-C: Ulrich & Borenstein's VFH+ (ICRA 1998) on the same obstacle polygons,
plus a penalty on heading directions whose short look-ahead point lies in the current enemy FoV union.

The four stages of VFH+ are pure functions of arrays, so a scene can be built by hand:
1. `primary_histogram`: obstacle "cells" (points sampled along the polygon and wall boundaries) inside the
   active window vote m = 1 - (d / window)^2 into every sector within the enlargement angle
   asin((r + d_s) / d) of their direction (VFH+'s a - b d^2 with certainty 1, zero at the window's edge).
2. `binary_histogram`: two thresholds with hysteresis (above `high` blocked, below `low` free, in between
   as at the previous step).
3. `masked_histogram`: VFH+'s trajectory-circle test. The smoothing bounds how fast the velocity can turn at
   a given speed (`Dynamics.turn_per_step`); that gives the turning radius, and a cell overlapping the left
   (right) circle blocks every direction beyond it on that side.
4. `select_direction`: valleys (runs of free sectors) wider than s_max sectors give candidates s_max / 2 in
   from each border plus the target direction if it lies between them; narrow valleys give their centre. The
   cost mu1 |c - target| + mu2 |c - heading| + mu3 |c - previous| (in sectors) picks one, plus `mu_exposure`
   for a candidate whose look-ahead point is seen. So that an exposure-free heading can win, each wide
   valley also offers its unexposed direction nearest the target (within the safe span between its
   border candidates).
Speed follows VFH's rule v = v_max (1 - min(H_c, h_m) / h_m), floored at `min_speed`, where H_c is the
primary density in the chosen direction.
"""

from __future__ import annotations

import math

import numpy as np

from actors.policies._planning import WALL_RADIUS, Dynamics, heading_of
from actors.world import World
from common.geometry import EnemyState, Obstacles, seen_by


def boundary_samples(obstacles: Obstacles, bounds: tuple[float, float, float, float], spacing: float) -> np.ndarray:
    """(S, 2) points every `spacing` m along each obstacle's boundary and the wall surfaces: VFH's cells."""
    if spacing <= 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    x0, y0, x1, y1 = bounds
    w = WALL_RADIUS
    walls = np.array([[[x0 + w, y0 + w], [x1 - w, y0 + w]], [[x1 - w, y0 + w], [x1 - w, y1 - w]],
                      [[x1 - w, y1 - w], [x0 + w, y1 - w]], [[x0 + w, y1 - w], [x0 + w, y0 + w]]])  # fmt: skip
    edges = np.concatenate([obstacles.edges.reshape(-1, 2, 2), walls])
    out = []
    for a, b in edges:
        n = max(1, int(math.ceil(math.hypot(*(b - a)) / spacing)))
        t = np.arange(n)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out)


def primary_histogram(
    position: np.ndarray, samples: np.ndarray, n_sectors: int, window: float, enlarge: float
) -> np.ndarray:
    """(n_sectors,) polar obstacle density around `position`; sector k is centred on the angle 2 pi k / n."""
    rel = samples - position
    d = np.hypot(rel[:, 0], rel[:, 1])
    keep = d < window
    rel, d = rel[keep], d[keep]
    if len(d) == 0:
        return np.zeros(n_sectors)
    magnitude = 1.0 - (d / window) ** 2
    direction = np.arctan2(rel[:, 1], rel[:, 0])
    # A cell closer than r + d_s covers the whole half plane toward it.
    spread = np.arcsin(np.minimum(1.0, enlarge / np.maximum(d, 1e-9)))
    centres = 2 * np.pi * np.arange(n_sectors) / n_sectors
    off = np.abs((centres[:, None] - direction[None] + np.pi) % (2 * np.pi) - np.pi)
    return (off <= spread[None]) @ magnitude


def binary_histogram(primary: np.ndarray, previous: np.ndarray | None, low: float, high: float) -> np.ndarray:
    """(n,) bool, True = blocked: above `high`, or between the thresholds and blocked at the previous step."""
    if low > high:
        raise ValueError(f"low threshold {low} above high threshold {high}")
    before = np.zeros(len(primary), dtype=bool) if previous is None else previous
    return (primary > high) | ((primary >= low) & before)


def masked_histogram(
    blocked: np.ndarray,
    position: np.ndarray,
    heading: float,
    samples: np.ndarray,
    turn_radius: float,
    enlarge: float,
    window: float,
) -> np.ndarray:
    """(n,) bool, True = blocked: the binary histogram plus the directions the agent cannot turn to because a
    cell overlaps its left or right trajectory circle (radius `turn_radius`, enlarged by r + d_s)."""
    n = len(blocked)
    out = blocked.copy()
    if turn_radius <= 0:
        return out
    rel = samples - position
    d = np.hypot(rel[:, 0], rel[:, 1])
    rel = rel[d < window]
    if len(rel) == 0:
        return out
    rel_dir = (np.arctan2(rel[:, 1], rel[:, 0]) - heading + np.pi) % (2 * np.pi) - np.pi
    c, s = math.cos(heading), math.sin(heading)
    left_c = turn_radius * np.array([-s, c])  # circle centres relative to the agent
    right_c = -left_c
    reach2 = (turn_radius + enlarge) ** 2
    hits_left = (((rel - left_c) ** 2).sum(axis=1) < reach2) & (rel_dir >= 0)
    hits_right = (((rel - right_c) ** 2).sum(axis=1) < reach2) & (rel_dir < 0)
    phi_left = rel_dir[hits_left].min() if hits_left.any() else math.pi
    phi_right = rel_dir[hits_right].max() if hits_right.any() else -math.pi
    sector_rel = (2 * np.pi * np.arange(n) / n - heading + np.pi) % (2 * np.pi) - np.pi
    return out | (sector_rel > phi_left) | (sector_rel < phi_right)


def valleys(blocked: np.ndarray) -> list[tuple[int, int]]:
    """Runs of free sectors as (right border, left border) sector indices, inclusive, counter-clockwise from the
    right border (so a run may wrap through sector 0). All free: one run (0, n - 1); all blocked: none."""
    n = len(blocked)
    if not blocked.any():
        return [(0, n - 1)]
    first = int(np.argmax(blocked))
    free = ~np.concatenate([blocked[first:], blocked[:first]])  # starts blocked, so no run wraps in this frame
    edges = np.diff(np.r_[0, free.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(int((s + first) % n), int((e + first) % n)) for s, e in zip(starts, ends, strict=True)]


def sector_distance(a: np.ndarray | float, b: np.ndarray | float, n: int) -> np.ndarray:
    """Circular distance between (fractional) sector positions."""
    d = np.abs(np.asarray(a, dtype=float) - b) % n
    return np.minimum(d, n - d)


def candidate_directions(
    blocked: np.ndarray, target: float, s_max: int, exposed: np.ndarray | None = None
) -> np.ndarray:
    """VFH+ candidate directions (fractional sectors in [0, n)) from the valleys of a masked histogram; with
    `exposed` (n,) bool, each wide valley also offers its unexposed sector nearest the target."""
    n = len(blocked)
    out: list[float] = []
    for right, left in valleys(blocked):
        width = (left - right) % n + 1
        if width == n:  # no obstacle at all: the target direction itself is safe
            out.append(target % n)
            span = np.arange(n)
        elif width > s_max:
            # Unwrapped sector positions, counter-clockwise from the right border.
            c_right, c_left = right + s_max / 2, right + width - 1 - s_max / 2
            out += [c_right % n, c_left % n]
            t = target if target >= right else target + n
            if c_right <= t <= c_left:
                out.append(target % n)
            span = np.arange(math.ceil(c_right), math.floor(c_left) + 1) % n
        else:
            out.append((right + (width - 1) / 2) % n)
            continue
        if exposed is not None:
            free = span[~exposed[span]]
            if len(free):
                out.append(float(free[np.argmin(sector_distance(free, target, n))]))
    return np.array(out)


def select_direction(
    blocked: np.ndarray,
    target: float,
    heading: float,
    previous: float,
    s_max: int,
    weights: tuple[float, float, float] = (5.0, 2.0, 2.0),
    exposed: np.ndarray | None = None,
    mu_exposure: float = 0.0,
) -> float | None:
    """The cheapest candidate direction (fractional sector), or None when every sector is blocked.

    target, heading and previous are sector positions; weights are (mu1, mu2, mu3) with mu1 > mu2 + mu3 for a
    goal-oriented agent (Ulrich & Borenstein use 5, 2, 2).
    """
    n = len(blocked)
    cands = candidate_directions(blocked, target, s_max, exposed)
    if len(cands) == 0:
        return None
    mu1, mu2, mu3 = weights
    cost = (
        mu1 * sector_distance(cands, target, n)
        + mu2 * sector_distance(cands, heading, n)
        + mu3 * sector_distance(cands, previous, n)
    )
    if exposed is not None:
        cost = cost + mu_exposure * exposed[np.rint(cands).astype(int) % n]
    return float(cands[np.argmin(cost)])


def exposed_sectors(
    position: np.ndarray, n_sectors: int, lookahead: float, enemies: EnemyState, occluders: np.ndarray
) -> np.ndarray:
    """(n,) bool: the look-ahead point `lookahead` m along each sector's direction is seen by an enemy now."""
    angles = 2 * np.pi * np.arange(n_sectors) / n_sectors
    points = position + lookahead * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return seen_by(points, enemies, occluders).any(axis=1)


class VFHPlusPolicy:
    """VFH+ toward the goal with an enemy-exposure penalty; see the module docstring for the stages."""

    def __init__(
        self,
        n_sectors: int = 72,
        window: float = 2.5,
        safety_distance: float = 0.2,
        low_threshold: float = 2.0,
        high_threshold: float = 6.0,
        s_max: int = 16,
        weights: tuple[float, float, float] = (5.0, 2.0, 2.0),
        mu_exposure: float = 60.0,
        lookahead: float = 2.0,
        slowdown_density: float = 10.0,
        min_speed: float = 0.5,
        sample_spacing: float = 0.1,
        command_limit: float = 2.0,
    ):
        """
        Args:
            n_sectors: histogram resolution (72 = 5 deg, as in VFH+).
            window: radius of the active window (m); cells beyond it are ignored.
            safety_distance: d_s added to the agent radius when enlarging cells (m).
            low_threshold, high_threshold: binary-histogram hysteresis thresholds (polar density).
            s_max: sectors above which a valley is wide (16 = 80 deg, as in VFH+).
            weights: (mu1, mu2, mu3) for target, current heading and previous direction.
            mu_exposure: cost (in sector units, like the mu terms) of a direction whose look-ahead is seen.
            lookahead: distance of the exposure look-ahead point (m).
            slowdown_density: h_m of the speed rule; the polar density at which the agent crawls.
            min_speed: speed floor as a fraction of v_max.
            sample_spacing: spacing of the boundary cells (m), VFH's grid resolution.
            command_limit: |u| bound as a multiple of v_max (see actors.policies._planning).
        """
        if n_sectors < 8 or not 0 < s_max < n_sectors:
            raise ValueError(f"need n_sectors >= 8 and 0 < s_max < n_sectors, got {n_sectors}, {s_max}")
        if window <= 0 or safety_distance < 0 or lookahead <= 0 or slowdown_density <= 0:
            raise ValueError("need window, lookahead and slowdown_density > 0 and safety_distance >= 0")
        if low_threshold > high_threshold or not 0 <= min_speed <= 1:
            raise ValueError("need low_threshold <= high_threshold and 0 <= min_speed <= 1")
        self.n_sectors = n_sectors
        self.window = window
        self.safety_distance = safety_distance
        self.low_threshold = low_threshold
        self.high_threshold = high_threshold
        self.s_max = s_max
        self.weights = weights
        self.mu_exposure = mu_exposure
        self.lookahead = lookahead
        self.slowdown_density = slowdown_density
        self.min_speed = min_speed
        self.sample_spacing = sample_spacing
        self.command_limit = command_limit

    def reset(self, world: World) -> None:
        """Lay out the map's boundary cells; forget the histogram's hysteresis and the previous direction."""
        self.dynamics = Dynamics.of(world.cfg, self.command_limit)
        self.samples = boundary_samples(world.obstacles, world.cfg.bounds, self.sample_spacing)
        self.enlarge = world.cfg.agent_radius + self.safety_distance
        self._binary: np.ndarray | None = None
        self._previous: float | None = None

    def _sector(self, angle: float) -> float:
        return (angle / (2 * math.pi) * self.n_sectors) % self.n_sectors

    def command(self, world: World) -> np.ndarray:
        """The command toward the chosen VFH+ direction at the rule's speed."""
        n = self.n_sectors
        pos, vel, goal = world.position, world.velocity, world.goal
        heading = heading_of(vel, pos, goal)
        target = self._sector(math.atan2(goal[1] - pos[1], goal[0] - pos[0]))
        primary = primary_histogram(pos, self.samples, n, self.window, self.enlarge)
        self._binary = binary_histogram(primary, self._binary, self.low_threshold, self.high_threshold)
        speed = math.hypot(*vel)
        turn = self.dynamics.turn_per_step(speed)
        radius = speed * self.dynamics.dt / turn if turn < math.pi else 0.0
        masked = masked_histogram(self._binary, pos, heading, self.samples, radius, self.enlarge, self.window)
        exposed = exposed_sectors(pos, n, self.lookahead, world.enemies, world.obstacle_edges)
        previous = target if self._previous is None else self._previous
        chosen = select_direction(
            masked, target, self._sector(heading), previous, self.s_max, self.weights, exposed, self.mu_exposure
        )
        if chosen is None:  # boxed in: creep toward the least dense sector
            chosen = float(np.argmin(primary))
        self._previous = chosen
        density = float(primary[int(round(chosen)) % n])
        v = self.dynamics.v_max * max(self.min_speed, 1.0 - min(density, self.slowdown_density) / self.slowdown_density)
        angle = 2 * math.pi * chosen / n
        return self.dynamics.command(np.array([v * math.cos(angle), v * math.sin(angle)]), vel)
