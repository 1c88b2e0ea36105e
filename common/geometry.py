"""Line of sight, who-sees-whom and visibility polygons (SPEC section 1).

Two views of the same sensing model, each where it is cheapest:
- `seen_by`: the exact test (sector or ring, then line of sight) of points against enemies. Small queries
  (the agent's exposure every step, the controller's predicted FoVs, n_vis) run as plain-float loops with
  a bounding-box-culled line-of-sight test; large ones as vectorized numpy. Both evaluate the same formulas
  in the same order, so they agree bit for bit. The same test against predicted enemies, which the
  planners and the hiding tracker ask every step (`seen_by_tracks`, `HeadingHypotheses.seen_chance`), is
  compiled with numba, again with the same formulas in the same order.
- `visibility_polygon(s)`: ray-cast, non-convex shapely polygons of what enemies see, for region questions
  (candidate masking, baselines' exposure penalties, rendering).
Obstacles arrive either as a flat edge array (E, 2, 2) built by `polygon_edges` or as an `Obstacles`, which
lays out edges, bounding boxes and a pymunk query space once per map.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numba
import numpy as np
import pymunk
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

_EPS = 1e-9
#: Crossings this close to a segment's own end points (as a fraction of its length) do not block it.
_END_TOL = 1e-7
#: Queries with at most this many (point, enemy) pairs take the plain-float path of `seen_by`.
_SCALAR_PAIRS = 64
#: Ray lengths are kept at least this long so a polygon's vertices never collapse onto its apex.
_MIN_RAY = 1e-6


@dataclass(frozen=True)
class EnemyState:
    """Enemies at one instant: positions (M, 2), headings (M,), full FoV apertures (M,) in rad."""

    pos: np.ndarray
    heading: np.ndarray
    aperture: np.ndarray
    fov_range: float
    ring_range: float

    @property
    def count(self) -> int:
        return len(self.pos)

    @functools.cached_property
    def trig(self) -> tuple[list[float], list[float], list[float]]:
        """(cos heading, sin heading, cos(aperture / 2)) per enemy as plain floats, computed once per state
        (the arrays are not to be changed in place once it has been read)."""
        heading = np.asarray(self.heading, dtype=float).reshape(-1).tolist()
        aperture = np.asarray(self.aperture, dtype=float).reshape(-1).tolist()
        if len(aperture) == 1:  # one aperture for all
            aperture = aperture * len(heading)
        return (
            [math.cos(h) for h in heading],
            [math.sin(h) for h in heading],
            [math.cos(min(max(a, 0.0), 2 * math.pi) / 2) for a in aperture],
        )

    def moved(self, displacement: np.ndarray) -> "EnemyState":
        """The same enemies shifted by (M, 2) displacements (used for predicted FoVs)."""
        return EnemyState(self.pos + displacement, self.heading, self.aperture, self.fov_range, self.ring_range)


def polygon_edges(polygons: Sequence[np.ndarray]) -> np.ndarray:
    """All edges of closed polygons as an (E, 2, 2) array of (start, end) points."""
    if not len(polygons):
        return np.zeros((0, 2, 2))
    return np.concatenate([np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polygons]).astype(float)


def box_edges(bounds: tuple[float, float, float, float]) -> np.ndarray:
    """The four walls of the workspace as edges."""
    x0, y0, x1, y1 = bounds
    return polygon_edges([np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def segments_blocked(p: np.ndarray, q: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Whether each segment p[i] -> q[i] crosses any edge. p, q: (..., 2); returns (...) bool.

    Touching an edge at the segment's own end points does not count, so a point on an obstacle's surface
    can still be seen from outside.
    """
    if len(edges) == 0:
        return np.zeros(p.shape[:-1], dtype=bool)
    d = (q - p)[..., None, :]  # (..., 1, 2)
    a = edges[:, 0]
    e = edges[:, 1] - a  # (E, 2)
    ap = a - p[..., None, :]  # (..., E, 2)
    denom = _cross(d, e)
    parallel = np.abs(denom) < _EPS
    safe = np.where(parallel, 1.0, denom)
    t = _cross(ap, e) / safe  # along the segment
    s = _cross(ap, d) / safe  # along the edge
    hit = ~parallel & (t > _END_TOL) & (t < 1 - _END_TOL) & (s >= 0) & (s <= 1)
    return hit.any(axis=-1)


def in_field_of_view(points: np.ndarray, enemies: EnemyState) -> np.ndarray:
    """(P, M) bool: point p within enemy m's sector or ring, ignoring occlusion.

    In the sector means within fov_range and cos(off-axis angle) >= cos(aperture / 2), tested as
    rel . axis >= |rel| cos(aperture / 2) (no angle wrapping).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    dx = points[:, None, 0] - enemies.pos[None, :, 0]
    dy = points[:, None, 1] - enemies.pos[None, :, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    cos_h, sin_h, cos_half = (np.array(v) for v in enemies.trig)
    along = dx * cos_h + dy * sin_h
    in_sector = (dist <= enemies.fov_range) & (along >= dist * cos_half)
    return in_sector | (dist <= enemies.ring_range)


def _edges_of(occluders: "np.ndarray | Obstacles") -> np.ndarray:
    return occluders.edges if isinstance(occluders, Obstacles) else np.asarray(occluders, dtype=float).reshape(-1, 2, 2)


def seen_by(points: np.ndarray, enemies: EnemyState, occluders: "np.ndarray | Obstacles") -> np.ndarray:
    """(P, M) bool: enemy m sees point p (within its sector or ring, with a clear line of sight).

    `occluders` are obstacle edges (E, 2, 2) or an `Obstacles` (faster for small queries).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if enemies.count == 0:
        return np.zeros((len(points), 0), dtype=bool)
    if isinstance(occluders, Obstacles) and len(points) * enemies.count <= _SCALAR_PAIRS:
        return _seen_by_scalar(points, enemies, occluders)
    in_fov = in_field_of_view(points, enemies)
    if not in_fov.any():
        return in_fov
    pi, mi = np.nonzero(in_fov)
    blocked = segments_blocked(enemies.pos[mi], points[pi], _edges_of(occluders))
    out = np.zeros_like(in_fov)
    out[pi[~blocked], mi[~blocked]] = True
    return out


def predicted_seen(
    points: np.ndarray,
    times: np.ndarray,
    enemies: EnemyState,
    enemy_velocity: np.ndarray,
    occluders: "np.ndarray | Obstacles",
) -> np.ndarray:
    """(K, T) bool: point (k, t) would be seen by an enemy moved on at constant velocity for times[t] seconds.

    The same sensing test as `common.geometry.seen_by` (sector or ring, then line of sight through the
    occluders), with each time step's points tested against that step's predicted enemies; times of zero
    give the current FoV union, which the ray-cast visibility polygons approximate.
    """
    times = np.asarray(times, dtype=float)
    tracks = enemies.pos[None] + times[:, None, None] * enemy_velocity[None]
    return seen_by_tracks(points, tracks, enemies.heading[None], enemies.aperture, enemies, occluders).any(axis=2)


@dataclass(frozen=True)
class HeadingHypotheses:
    """Enemy tracks whose heading drifts as the world turns it: by N(0, turn_std) every step, then a step
    along the new heading. Track j is off by spread[j] turn_std sqrt(n) after n steps, and its motion turns
    with it; `seen_chance` tests points at the step counts the tracks were laid out for. The hiding tracker
    plans with these, and the exposure features predict with them (docs/method.md)."""

    dt: float
    """Seconds per enemy step."""
    drift: np.ndarray
    """(T, J) heading offset of each track at each tested time (rad)."""
    walk: np.ndarray
    """(T, J, 2) path so far in the frame of the enemy's present motion, in units of one step's length."""

    @classmethod
    def after(cls, steps: np.ndarray, spread: Sequence[float], turn_std: float, dt: float) -> "HeadingHypotheses":
        """Tracks tested after `steps` (T,) enemy steps (each >= 1), one per value of `spread` (in standard
        deviations of the drift)."""
        steps = np.asarray(steps, dtype=int)
        n = np.arange(1, int(steps.max()) + 1)
        drift = np.asarray(spread, dtype=float)[None, :] * (turn_std * np.sqrt(n))[:, None]
        walk = np.cumsum(np.stack([np.cos(drift), np.sin(drift)], axis=-1), axis=0)
        return cls(float(dt), drift[steps - 1], walk[steps - 1])

    def seen_chance(
        self, points: np.ndarray, enemies: EnemyState, enemy_velocity: np.ndarray, occluders: "np.ndarray | Obstacles"
    ) -> np.ndarray:
        """(K, T): the chance over the tracks (equally likely) that any enemy sees point (k, t) at time t."""
        # Both the cone and the motion turn by the drift (in the world an enemy walks where it looks; a
        # perceived one may not, so each keeps its own direction).
        headings = np.asarray(enemies.heading, dtype=float)[None, :, None] + self.drift[:, None, :]  # (T, M, J)
        return _hypotheses_seen_chance(
            np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(enemies.pos, dtype=float),
            np.asarray(enemy_velocity, dtype=float).reshape(-1, 2) * self.dt, self.walk,
            np.cos(headings), np.sin(headings), _cos_half(enemies.aperture, enemies.count),
            float(enemies.fov_range), float(enemies.ring_range), _edge_array(occluders),
        )  # fmt: skip


def seen_by_tracks(
    points: np.ndarray,
    tracks: np.ndarray,
    headings: np.ndarray,
    apertures: np.ndarray,
    enemies: EnemyState,
    occluders: "np.ndarray | Obstacles",
) -> np.ndarray:
    """(K, T, M) bool: point (k, t) would be seen by a sensor at tracks[t, m] (T, M, 2) looking along
    headings[t, m] ((T, M) or (1, M) for all times) with full aperture apertures[m] ((M,), or (1,) for all)
    and `enemies`' ranges: the test of `seen_by` (sector or ring, then line of sight through the occluders)
    for any predicted motion, one track per hypothesis. Called every planning step, so compiled
    (`_seen_by_tracks`)."""
    headings = np.asarray(headings, dtype=float)
    return _seen_by_tracks(
        np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(tracks, dtype=float), np.cos(headings),
        np.sin(headings), _cos_half(apertures, tracks.shape[1]), float(enemies.fov_range),
        float(enemies.ring_range), _edge_array(occluders),
    )  # fmt: skip


def _cos_half(apertures: np.ndarray, count: int) -> np.ndarray:
    """cos(aperture / 2) per sensor, (count,), from one aperture per sensor or one for all."""
    cos_half = np.cos(np.asarray(apertures, dtype=float).reshape(-1) / 2)
    return cos_half if len(cos_half) == count else np.full(count, cos_half[0])


def _edge_array(occluders: "np.ndarray | Obstacles") -> np.ndarray:
    return np.ascontiguousarray(_edges_of(occluders), dtype=float)


# The compiled kernels below evaluate the sector-or-ring test and `segments_blocked`'s crossing test in the
# same order on plain floats (the trigonometry stays in numpy), so they give what the vectorized numpy they
# replaced gave, bit for bit (bench/world.py checks); numpy spent a planning step in ~100 calls on arrays of
# a few hundred elements.


@numba.njit(cache=True)
def _sees(ex, ey, rx, ry, ch, sh, cos_half, fov_range, ring_range, edges):
    """Whether a sensor at (ex, ey) facing (ch, sh) sees the point (ex + rx, ey + ry): sector or ring, then
    no edge crossed (stopping at the first)."""
    dist = math.hypot(rx, ry)
    if not (dist <= ring_range or (dist <= fov_range and rx * ch + ry * sh >= dist * cos_half)):
        return False
    for i in range(edges.shape[0]):
        ax, ay = edges[i, 0, 0], edges[i, 0, 1]
        wx, wy = edges[i, 1, 0] - ax, edges[i, 1, 1] - ay
        denom = rx * wy - ry * wx
        if abs(denom) < _EPS:
            continue
        apx, apy = ax - ex, ay - ey
        along = (apx * wy - apy * wx) / denom
        if _END_TOL < along < 1 - _END_TOL and 0 <= (apx * ry - apy * rx) / denom <= 1:
            return False
    return True


@numba.njit(cache=True)
def _seen_by_tracks(points, tracks, cos_h, sin_h, cos_half, fov_range, ring_range, edges):
    """`seen_by_tracks` on prepared arrays (cos_h, sin_h: (T, M) or (1, M))."""
    K, T, M = points.shape[0], points.shape[1], tracks.shape[1]
    seen = np.zeros((K, T, M), dtype=np.bool_)
    for t in range(T):
        th = t if cos_h.shape[0] > 1 else 0
        for m in range(M):
            ex, ey = tracks[t, m, 0], tracks[t, m, 1]
            for k in range(K):
                seen[k, t, m] = _sees(
                    ex, ey, points[k, t, 0] - ex, points[k, t, 1] - ey, cos_h[th, m], sin_h[th, m], cos_half[m],
                    fov_range, ring_range, edges,
                )  # fmt: skip
    return seen


@numba.njit(cache=True)
def _hypotheses_seen_chance(points, pos, step, walk, cos_h, sin_h, cos_half, fov_range, ring_range, edges):
    """`HeadingHypotheses.seen_chance` on prepared arrays: track j of enemy m at time t is at pos[m] plus
    walk[t, j] turned into the frame of its step (M, 2); cos_h, sin_h: (T, M, J)."""
    K, T, M, J = points.shape[0], points.shape[1], pos.shape[0], walk.shape[1]
    chance = np.empty((K, T))
    tracks = np.empty((T, M, J, 2))
    for t in range(T):
        for m in range(M):
            ux, uy = step[m, 0], step[m, 1]
            for j in range(J):
                wx, wy = walk[t, j, 0], walk[t, j, 1]
                tracks[t, m, j, 0] = pos[m, 0] + (ux * wx - uy * wy)
                tracks[t, m, j, 1] = pos[m, 1] + (uy * wx + ux * wy)
    for k in range(K):
        for t in range(T):
            unseen = 1.0
            for m in range(M):
                count = 0
                for j in range(J):
                    ex, ey = tracks[t, m, j, 0], tracks[t, m, j, 1]
                    count += _sees(
                        ex, ey, points[k, t, 0] - ex, points[k, t, 1] - ey, cos_h[t, m, j], sin_h[t, m, j],
                        cos_half[m], fov_range, ring_range, edges,
                    )  # fmt: skip
                unseen *= 1.0 - count / J
            chance[k, t] = 1.0 - unseen
    return chance


def sees_point(
    ex: float, ey: float, hx: float, hy: float, cos_half: float, fov_range: float, ring_range: float,
    px: float, py: float, obstacles: "Obstacles",
) -> bool:
    """One (enemy, point) pair of `seen_by` on plain floats, the same arithmetic as `in_field_of_view`: an
    enemy at (ex, ey) facing the unit vector (hx, hy) with cos(aperture / 2) = cos_half sees (px, py)."""
    dx, dy = px - ex, py - ey
    dist = math.sqrt(dx * dx + dy * dy)
    if dist <= ring_range or (dist <= fov_range and dx * hx + dy * hy >= dist * cos_half):
        return not obstacles.blocked(ex, ey, px, py)
    return False


def _seen_by_scalar(points: np.ndarray, enemies: EnemyState, obstacles: "Obstacles") -> np.ndarray:
    """`seen_by` as plain-float loops over `sees_point`."""
    out = np.zeros((len(points), enemies.count), dtype=bool)
    fov, ring = float(enemies.fov_range), float(enemies.ring_range)
    pts = points.tolist()
    cos_h, sin_h, cos_half = enemies.trig
    for m, (ex, ey) in enumerate(enemies.pos.tolist()):
        hx, hy, c = cos_h[m], sin_h[m], cos_half[m]
        for p, (px, py) in enumerate(pts):
            out[p, m] = sees_point(ex, ey, hx, hy, c, fov, ring, px, py, obstacles)
    return out


def enemies_seeing(point: np.ndarray, enemies: EnemyState, occluders: "np.ndarray | Obstacles") -> np.ndarray:
    """Indices of the enemies that see one point."""
    return np.flatnonzero(seen_by(np.asarray(point, dtype=float)[None], enemies, occluders)[0])


def _ray_distances(
    origins: np.ndarray, cos: np.ndarray, sin: np.ndarray, caps: np.ndarray, edges: np.ndarray
) -> np.ndarray:
    """(M, R) distance from origin m along the unit direction (cos, sin)[m, r] to the first edge, capped at
    caps[m, r].

    Each origin tests the edges whose bounding box meets the square around it of half-side its longest cap
    (a handful of a map's ~30 edges), all origins in one (M, K, R) computation, K the largest such count.
    Rows with fewer fill up with other edges: any edge's hit is a real one, the cull only saves work. With
    arrays this small the time goes into the number of numpy calls, not their size.
    """
    if len(edges) == 0:
        return np.array(caps, dtype=float)
    reach = caps.max(axis=1)[:, None, None]
    lo, hi = np.minimum(edges[:, 0], edges[:, 1]), np.maximum(edges[:, 0], edges[:, 1])  # (E, 2) bounding boxes
    near = ((lo[None] <= origins[:, None] + reach) & (hi[None] >= origins[:, None] - reach)).all(axis=2)  # (M, E)
    k = int(near.sum(axis=1).max())
    if k == 0:
        return np.array(caps, dtype=float)
    sel = edges[np.argsort(~near, axis=1, kind="stable")[:, :k]]  # (M, K, 2, 2), the near edges first
    a = sel[:, :, 0] - origins[:, None]  # edge starts relative to the origin, (M, K, 2)
    e = sel[:, :, 1] - sel[:, :, 0]
    ax, ay, ex, ey = a[..., 0:1], a[..., 1:2], e[..., 0:1], e[..., 1:2]  # (M, K, 1)
    dx, dy = cos[:, None], sin[:, None]  # (M, 1, R)
    denom = dx * ey - dy * ex  # d x e, (M, K, R)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / denom  # along the ray: (a x e) / (d x e)
        s = (ax * dy - ay * dx) / denom  # along the edge: (a x d) / (d x e)
    # NaN/inf from parallel rays fail these comparisons, so they never hit.
    t = np.where((t > 0) & (np.abs(s - 0.5) <= 0.5), t, np.inf)
    return np.minimum(caps, t.min(axis=1))


def cast_rays(origin: np.ndarray, angles: np.ndarray, max_range: float, edges: np.ndarray) -> np.ndarray:
    """Distance along each ray from `origin` to the first edge, capped at max_range. angles: (R,)."""
    angles = np.asarray(angles, dtype=float).reshape(1, -1)
    caps = np.full(angles.shape, float(max_range))
    origin = np.asarray(origin, dtype=float).reshape(1, 2)
    return _ray_distances(origin, np.cos(angles), np.sin(angles), caps, np.asarray(edges, float).reshape(-1, 2, 2))[0]


@functools.lru_cache(maxsize=8)
def _ray_layout(n_rays: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray angles relative to the heading as half_aperture * scale + offset, counter-clockwise: `n_rays`
    sector rays from -a/2 to a/2, then max(n_rays // 4, 16) ring rays from a/2 to 2 pi - a/2; and which
    rays belong to the sector."""
    u = np.linspace(0.0, 1.0, n_rays)
    w = np.linspace(0.0, 1.0, max(n_rays // 4, 16))
    scale = np.concatenate([2 * u - 1, 1 - 2 * w])
    offset = np.concatenate([np.zeros(n_rays), 2 * np.pi * w])
    return scale, offset, np.arange(len(scale)) < n_rays


def visibility_polygons(enemies: EnemyState, edges: np.ndarray, n_rays: int = 120) -> list[Polygon]:
    """One ray-cast visibility polygon per enemy: its sector united with its ring, as one star-shaped polygon.

    Inside the aperture the union reaches as far as the longer of the two ranges allows, outside it as far
    as the ring does, so the boundary is `n_rays` sector rays over [h - a/2, h + a/2] followed by
    max(n_rays // 4, 16) ring rays over the rest of the circle (both arcs include the aperture edges, where
    the boundary steps radially between the ranges). Vertices in angular order around the enemy with
    positive ray lengths make a simple polygon, so no repair or union is needed. Rays stop at `edges`.
    """
    if n_rays < 2:
        raise ValueError(f"n_rays must be >= 2, got {n_rays}")
    if enemies.count == 0:
        return []
    scale, offset, in_sector = _ray_layout(n_rays)
    half = np.minimum(np.maximum(np.asarray(enemies.aperture, dtype=float), 0.0), 2 * np.pi)[:, None] / 2
    angles = np.asarray(enemies.heading, dtype=float)[:, None] + half * scale + offset
    cos, sin = np.cos(angles), np.sin(angles)  # (M, R)
    # The arcs meet at the aperture edges: the ring's first ray is the sector's last, and its last ray closes
    # on the sector's first. Computed separately (h - a/2 + 2 pi against h - a/2) they differ by rounding,
    # which can fold the boundary back on itself where both rays hit the same wall.
    for c in (cos, sin):
        c[:, n_rays] = c[:, n_rays - 1]
        c[:, -1] = c[:, 0]
    far, ring = max(enemies.fov_range, enemies.ring_range), enemies.ring_range
    if all(0.0 < h < math.pi for h in half[:, 0].tolist()):
        caps = np.broadcast_to(np.where(in_sector, far, ring), angles.shape)
    else:
        # A full circle's sector closes on itself and leaves the ring no arc: collapse both onto one ray.
        full = half[:, 0] >= np.pi
        for c in (cos, sin):
            c[full, n_rays - 1 :] = c[full, :1]
        # A zero aperture has no sector and a full one no separate ring: no radial step in either case.
        sector_cap = np.where(half > 0, far, ring)
        caps = np.where(in_sector, sector_cap, np.where(full[:, None], sector_cap, ring))
    pos = np.asarray(enemies.pos, dtype=float)
    dist = np.maximum(_ray_distances(pos, cos, sin, caps, np.asarray(edges, dtype=float).reshape(-1, 2, 2)), _MIN_RAY)
    coords = np.empty((*angles.shape, 2))
    np.multiply(dist, cos, out=coords[..., 0])
    np.multiply(dist, sin, out=coords[..., 1])
    coords += pos[:, None, :]
    return list(shapely.polygons(coords))


def visibility_polygon(
    pos: np.ndarray,
    heading: float,
    aperture: float,
    fov_range: float,
    ring_range: float,
    edges: np.ndarray,
    n_rays: int = 120,
) -> Polygon:
    """What one enemy sees (see `visibility_polygons`)."""
    pos = np.asarray(pos, dtype=float).reshape(1, 2)
    one = EnemyState(pos, np.array([heading], float), np.array([aperture], float), fov_range, ring_range)
    return visibility_polygons(one, edges, n_rays)[0]


def visibility_union(polygons: Sequence[Polygon]):
    """Union of visibility polygons, prepared for fast repeated point tests (empty geometry if none)."""
    union = unary_union(list(polygons)) if len(polygons) else Polygon()
    shapely.prepare(union)
    return union


def points_in(region, points: np.ndarray) -> np.ndarray:
    """(P,) bool: which points lie inside a shapely region, or inside any of a sequence of polygons
    (boundary counts as inside). Testing the polygons one by one skips building their union."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if isinstance(region, shapely.Geometry):
        if region.is_empty:
            return np.zeros(len(points), dtype=bool)
        return shapely.intersects_xy(region, points[:, 0], points[:, 1])
    parts = np.asarray(list(region), dtype=object)
    if len(parts) == 0 or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    return shapely.intersects_xy(parts[:, None], points[None, :, 0], points[None, :, 1]).any(axis=0)


class Obstacles:
    """Convex counter-clockwise obstacle polygons with their edges, bounding boxes and a pymunk query space
    laid out once per map."""

    def __init__(self, polygons: Sequence[np.ndarray]):
        self.polygons = [np.asarray(p, dtype=float).reshape(-1, 2) for p in polygons]
        for i, poly in enumerate(self.polygons):
            if len(poly) < 3 or not np.all(np.isfinite(poly)):
                raise ValueError(f"obstacle {i} needs at least 3 finite vertices, got {poly.tolist()}")
        self.edges = polygon_edges(self.polygons)
        self.offsets = np.cumsum([0] + [len(p) for p in self.polygons[:-1]]).astype(int)
        self._a = self.edges[:, 0]
        self._e = self.edges[:, 1] - self._a
        self._ee = np.maximum((self._e * self._e).sum(-1), _EPS)
        self._owner = np.repeat(np.arange(len(self.polygons)), [len(p) for p in self.polygons])
        # Plain-float layout for `blocked`: per obstacle its bounding box and its edges as (ax, ay, ex, ey).
        self._boxes: list[tuple[float, float, float, float, list[list[float]]]] = []
        for p in self.polygons:
            (x0, y0), (x1, y1) = (p.min(axis=0) - _EPS).tolist(), (p.max(axis=0) + _EPS).tolist()
            self._boxes.append((x0, y0, x1, y1, np.hstack([p, np.roll(p, -1, 0) - p]).tolist()))
        # Single-point distance queries go to a static pymunk space: one C call beats a dozen small numpy ops.
        self._space = pymunk.Space()
        self._index: dict[pymunk.Shape, int] = {}
        for i, poly in enumerate(self.polygons):
            shape = pymunk.Poly(self._space.static_body, [tuple(v) for v in poly.tolist()])
            self._space.add(shape)
            self._index[shape] = i
        self._filter = pymunk.ShapeFilter()
        self._around: dict[tuple[int, float], np.ndarray] = {}
        self._route_graphs: dict[tuple[float, float, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.polygons)

    def around(self, n_angles: int, offset: float) -> np.ndarray:
        """(N, n_angles, 2) points around each obstacle: along rays from its vertex mean (inside a convex
        polygon) at evenly spaced angles, `offset` beyond its boundary. Computed once per (n_angles, offset)."""
        key = (n_angles, float(offset))
        if key not in self._around:
            angles = 2 * np.pi * np.arange(n_angles) / n_angles
            unit = np.stack([np.cos(angles), np.sin(angles)], axis=1)
            rings = []
            for poly in self.polygons:
                centre = poly.mean(axis=0)
                reach = cast_rays(centre, angles, 1e3, polygon_edges([poly]))
                rings.append(centre + (reach + offset)[:, None] * unit)
            self._around[key] = np.array(rings).reshape(len(self.polygons), n_angles, 2)
        return self._around[key]

    def blocked(self, ax: float, ay: float, bx: float, by: float) -> bool:
        """Whether the segment a -> b crosses an obstacle edge (`segments_blocked` for one segment, the same
        arithmetic on plain floats after a bounding-box cull)."""
        return next(self._crossed(ax, ay, bx, by), None) is not None

    def blocking(self, ax: float, ay: float, bx: float, by: float) -> list[int]:
        """Indices of the obstacles whose edges the segment a -> b crosses (`blocked`, per obstacle)."""
        return list(self._crossed(ax, ay, bx, by))

    def _crossed(self, ax: float, ay: float, bx: float, by: float) -> Iterator[int]:
        """The obstacles the segment a -> b crosses, lazily (so `blocked` stops at the first)."""
        dx, dy = bx - ax, by - ay
        lox, hix = (ax, bx) if ax <= bx else (bx, ax)
        loy, hiy = (ay, by) if ay <= by else (by, ay)
        for i, (x0, y0, x1, y1, edges) in enumerate(self._boxes):
            if x0 > hix or x1 < lox or y0 > hiy or y1 < loy:
                continue
            for px, py, ex, ey in edges:
                denom = dx * ey - dy * ex
                if abs(denom) < _EPS:
                    continue
                apx, apy = px - ax, py - ay
                t = (apx * ey - apy * ex) / denom
                if _END_TOL < t < 1 - _END_TOL and 0 <= (apx * dy - apy * dx) / denom <= 1:
                    yield i
                    break

    def _maybe_within(self, x: float, y: float, max_distance: float) -> bool:
        """Whether some obstacle's bounding box comes within max_distance of (x, y): a cheap pre-check that
        spares most pymunk queries (their Python wrapper costs more than the C query)."""
        for x0, y0, x1, y1, _ in self._boxes:
            if x0 - max_distance <= x <= x1 + max_distance and y0 - max_distance <= y <= y1 + max_distance:
                return True
        return False

    def near_list(self, x: float, y: float, max_distance: float) -> list[tuple[float, float, float, int]]:
        """(px, py, signed distance, obstacle index) of the nearest surface point of every obstacle within
        max_distance of (x, y), as plain floats; the distance is negative inside an obstacle."""
        if not self._maybe_within(x, y, max_distance):
            return []
        hits = self._space.point_query((x, y), max_distance, self._filter)
        return [(h.point.x, h.point.y, h.distance, self._index[h.shape]) for h in hits]

    def near(self, point: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface point of every obstacle within max_distance of one point: ((n, 2), (n,)).

        Distances are negative inside an obstacle.
        """
        hits = self.near_list(float(point[0]), float(point[1]), max_distance)
        if not hits:
            return np.zeros((0, 2)), np.zeros(0)
        arr = np.array(hits)[:, :3]
        return arr[:, :2], arr[:, 2]

    def nearest_within(self, point, max_distance: float) -> tuple[tuple[float, float], float] | None:
        """The nearest obstacle surface point within max_distance of one point and its signed distance."""
        x, y = float(point[0]), float(point[1])
        if not self._maybe_within(x, y, max_distance):
            return None
        hit = self._space.point_query_nearest((x, y), max_distance, self._filter)
        return None if hit is None else ((hit.point.x, hit.point.y), hit.distance)

    def distance(self, point) -> float:
        """Signed distance from one point to the nearest obstacle surface (negative inside; inf if none)."""
        hit = self._space.point_query_nearest((float(point[0]), float(point[1])), math.inf, self._filter)
        return math.inf if hit is None else hit.distance

    def contains(self, x: float, y: float) -> bool:
        """Whether (x, y) lies strictly inside an obstacle."""
        hit = self._space.point_query_nearest((x, y), 0.0, self._filter)
        return hit is not None and hit.distance < 0

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest boundary point of each polygon to each point and the distance: ((P, N, 2), (P, N))."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if not self.polygons:
            return np.zeros((len(points), 0, 2)), np.zeros((len(points), 0))
        rel = points[:, None, :] - self._a[None]  # (P, E, 2)
        t = np.clip((rel * self._e).sum(-1) / self._ee, 0.0, 1.0)
        on_edge = self._a + t[..., None] * self._e
        diff = points[:, None, :] - on_edge
        dist = np.hypot(diff[..., 0], diff[..., 1])
        best = np.minimum.reduceat(dist, self.offsets, axis=1)
        # Among each polygon's edges take one that attains the minimum.
        masked = np.where(dist == best[:, self._owner], np.arange(len(self.edges))[None], len(self.edges))
        first = np.minimum.reduceat(masked, self.offsets, axis=1)
        return np.take_along_axis(on_edge, first[..., None], axis=1), best

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(P, N) bool: point p lies inside (or on) polygon n."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if not self.polygons:
            return np.zeros((len(points), 0), dtype=bool)
        rel = points[:, None, :] - self._a[None]
        left = self._e[None, :, 0] * rel[..., 1] - self._e[None, :, 1] * rel[..., 0] >= 0
        return np.logical_and.reduceat(left, self.offsets, axis=1)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """(P,) distance to the nearest obstacle surface, negative inside one; inf with no obstacles."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if not self.polygons:
            return np.full(len(points), np.inf)
        _, dist = self.nearest(points)
        d = dist.min(axis=1)
        return np.where(self.inside(points).any(axis=1), -d, d)

    def routes_to(self, starts: np.ndarray, goal: np.ndarray, clearance: float) -> list[np.ndarray]:
        """The shortest path from each start to `goal` that keeps `clearance` off every obstacle's corners, as a
        polyline (start, ..., goal) per start: a visibility graph over the corners pushed out by `clearance`.
        A start inside an obstacle leaves it straight (that obstacle's edges do not block its first leg); a
        start with no corner in sight goes straight to the goal."""
        starts = np.asarray(starts, dtype=float).reshape(-1, 2)
        goal = np.asarray(goal, dtype=float).reshape(2)
        if not self.polygons:
            return [np.stack([s, goal]) for s in starts]
        nodes, to_goal, next_hop = self._route_graph(goal, clearance)
        blocked = segments_blocked(np.repeat(starts[:, None], len(nodes), 1), np.broadcast_to(nodes, (len(starts), *nodes.shape)), self.edges)
        for i, inside in enumerate(self.inside(starts)):
            if inside.any():
                free = self.edges[~inside[self._owner]]
                blocked[i] = segments_blocked(np.repeat(starts[i : i + 1], len(nodes), 0), nodes, free)
        cost = np.where(blocked, np.inf, np.hypot(*(nodes[None] - starts[:, None]).transpose(2, 0, 1)) + to_goal[None])
        routes = []
        for s, row in zip(starts, cost):
            k = int(np.argmin(row))
            if not np.isfinite(row[k]):
                routes.append(np.stack([s, goal]))
                continue
            hops = [s]
            while k >= 0:
                hops.append(nodes[k])
                k = int(next_hop[k])
            routes.append(np.array(hops))
        return routes

    def _route_graph(self, goal: np.ndarray, clearance: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The corners pushed out by `clearance` (those outside every obstacle), then the goal, with each one's
        distance to the goal along the graph and its next hop there (-1 for the goal); computed once per goal."""
        key = (float(goal[0]), float(goal[1]), float(clearance))
        if key not in self._route_graphs:
            corners = []
            for poly in self.polygons:
                # Counter-clockwise: an edge's outward normal is its direction turned clockwise.
                into, out = poly - np.roll(poly, 1, 0), np.roll(poly, -1, 0) - poly
                n_in = np.stack([into[:, 1], -into[:, 0]], 1) / np.maximum(np.hypot(*into.T), _EPS)[:, None]
                n_out = np.stack([out[:, 1], -out[:, 0]], 1) / np.maximum(np.hypot(*out.T), _EPS)[:, None]
                bisector = n_in + n_out
                bisector /= np.maximum(np.hypot(*bisector.T), _EPS)[:, None]
                # Far enough along the bisector that both edges' lines are `clearance` away (capped for spikes).
                reach = clearance / np.maximum((bisector * n_in).sum(1), 0.25)
                corners.append(poly + reach[:, None] * bisector)
            corners = np.concatenate(corners)
            corners = corners[~self.inside(corners).any(axis=1)]
            nodes = np.vstack([corners, goal])
            blocked = segments_blocked(np.repeat(nodes[:, None], len(nodes), 1), np.broadcast_to(nodes, (len(nodes), *nodes.shape)), self.edges)
            length = np.hypot(*(nodes[None] - nodes[:, None]).transpose(2, 0, 1))
            weight = np.where(blocked | blocked.T, np.inf, length)
            to_goal, next_hop = _paths_to_last(weight)
            if len(self._route_graphs) >= 8:
                self._route_graphs.clear()
            self._route_graphs[key] = (nodes, to_goal, next_hop)
        return self._route_graphs[key]


def _paths_to_last(weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra on a dense symmetric (N, N) edge-length matrix (inf = no edge) toward node N - 1: each node's
    distance and next hop (-1 at the target and where unreachable)."""
    n = len(weight)
    dist = np.full(n, np.inf)
    dist[-1] = 0.0
    next_hop = np.full(n, -1)
    done = np.zeros(n, dtype=bool)
    for _ in range(n):
        u = int(np.argmin(np.where(done, np.inf, dist)))
        if done[u] or not np.isfinite(dist[u]):
            break
        done[u] = True
        through = dist[u] + weight[u]
        better = ~done & (through < dist)
        dist[better] = through[better]
        next_hop[better] = u
    return dist, next_hop

