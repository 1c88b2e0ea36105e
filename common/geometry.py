"""Line of sight, who-sees-whom and visibility polygons (SPEC section 1).

Two views of the same sensing model, each where it is cheapest:
- `seen_by`: the exact test (sector or ring, then line of sight) for arrays of points against arrays of
  enemies, vectorized numpy. The agent's exposure, n_vis and the controller's FoV terms use it.
- `visibility_polygon` / `visibility_union`: ray-cast, non-convex shapely polygons of what an enemy sees, for
  region questions (candidate masking, baselines' exposure penalties, rendering).
Obstacles arrive as a flat edge array (E, 2, 2) built once per map by `polygon_edges`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk
import shapely
from shapely.geometry import Polygon
from shapely.ops import unary_union

_EPS = 1e-9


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

    def moved(self, displacement: np.ndarray) -> "EnemyState":
        """The same enemies shifted by (M, 2) displacements (used for predicted FoVs)."""
        return EnemyState(self.pos + displacement, self.heading, self.aperture, self.fov_range, self.ring_range)


def polygon_edges(polygons: list[np.ndarray]) -> np.ndarray:
    """All edges of closed polygons as an (E, 2, 2) array of (start, end) points."""
    if not polygons:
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
    hit = ~parallel & (t > 1e-7) & (t < 1 - 1e-7) & (s >= 0) & (s <= 1)
    return hit.any(axis=-1)


def in_field_of_view(points: np.ndarray, enemies: EnemyState) -> np.ndarray:
    """(P, M) bool: point p within enemy m's sector or ring, ignoring occlusion."""
    rel = points[:, None, :] - enemies.pos[None, :, :]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    bearing = np.arctan2(rel[..., 1], rel[..., 0]) - enemies.heading[None, :]
    off_axis = np.abs((bearing + np.pi) % (2 * np.pi) - np.pi)
    in_sector = (dist <= enemies.fov_range) & (off_axis <= enemies.aperture[None, :] / 2)
    return in_sector | (dist <= enemies.ring_range)


def seen_by(points: np.ndarray, enemies: EnemyState, edges: np.ndarray) -> np.ndarray:
    """(P, M) bool: enemy m sees point p (within its sector or ring, with a clear line of sight)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if enemies.count == 0:
        return np.zeros((len(points), 0), dtype=bool)
    in_fov = in_field_of_view(points, enemies)
    if not in_fov.any():
        return in_fov
    pi, mi = np.nonzero(in_fov)
    blocked = segments_blocked(enemies.pos[mi], points[pi], edges)
    out = np.zeros_like(in_fov)
    out[pi[~blocked], mi[~blocked]] = True
    return out


def enemies_seeing(point: np.ndarray, enemies: EnemyState, edges: np.ndarray) -> np.ndarray:
    """Indices of the enemies that see one point."""
    return np.flatnonzero(seen_by(np.asarray(point, dtype=float)[None], enemies, edges)[0])


def cast_rays(origin: np.ndarray, angles: np.ndarray, max_range: float, edges: np.ndarray) -> np.ndarray:
    """Distance along each ray from `origin` to the first edge, capped at max_range. angles: (R,)."""
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (R, 2)
    if len(edges) == 0:
        return np.full(len(angles), float(max_range))
    a = edges[:, 0]
    e = edges[:, 1] - a
    ao = a - origin  # (E, 2)
    denom = dirs[:, None, 0] * e[None, :, 1] - dirs[:, None, 1] * e[None, :, 0]  # (R, E)
    parallel = np.abs(denom) < _EPS
    safe = np.where(parallel, 1.0, denom)
    t = (ao[None, :, 0] * e[None, :, 1] - ao[None, :, 1] * e[None, :, 0]) / safe
    s = (ao[None, :, 0] * dirs[:, None, 1] - ao[None, :, 1] * dirs[:, None, 0]) / safe
    valid = ~parallel & (t > 0) & (s >= 0) & (s <= 1)
    return np.minimum(np.where(valid, t, np.inf).min(axis=1), max_range)


def visibility_polygon(
    pos: np.ndarray,
    heading: float,
    aperture: float,
    fov_range: float,
    ring_range: float,
    edges: np.ndarray,
    n_rays: int = 120,
) -> Polygon:
    """What one enemy sees: its ray-cast sector (apex at the enemy) united with its ray-cast ring."""
    pos = np.asarray(pos, dtype=float)
    sector_angles = heading + np.linspace(-aperture / 2, aperture / 2, n_rays)
    ring_angles = np.linspace(-np.pi, np.pi, max(n_rays // 4, 16), endpoint=False)
    angles = np.concatenate([sector_angles, ring_angles])
    ranges = np.concatenate([np.full(len(sector_angles), fov_range), np.full(len(ring_angles), ring_range)])
    # One batched cast for both shapes: cap each ray at its own range.
    dist = np.minimum(cast_rays(pos, angles, max(fov_range, ring_range), edges), ranges)
    pts = pos + dist[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    sector = Polygon(np.vstack([pos[None], pts[: len(sector_angles)]]))
    ring = Polygon(pts[len(sector_angles) :])
    return shapely.union(sector.buffer(0), ring.buffer(0))


def visibility_polygons(enemies: EnemyState, edges: np.ndarray, n_rays: int = 120) -> list[Polygon]:
    """One visibility polygon per enemy."""
    return [
        visibility_polygon(p, h, a, enemies.fov_range, enemies.ring_range, edges, n_rays)
        for p, h, a in zip(enemies.pos, enemies.heading, enemies.aperture, strict=True)
    ]


def visibility_union(polygons: list[Polygon]):
    """Union of visibility polygons, prepared for fast repeated point tests (empty geometry if none)."""
    union = unary_union(polygons) if polygons else Polygon()
    shapely.prepare(union)
    return union


def points_in(region, points: np.ndarray) -> np.ndarray:
    """(P,) bool: which points lie inside a shapely region (boundary counts as inside)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if region.is_empty:
        return np.zeros(len(points), dtype=bool)
    return shapely.intersects_xy(region, points[:, 0], points[:, 1])


class Obstacles:
    """Convex counter-clockwise obstacle polygons with their edge arrays laid out once per map."""

    def __init__(self, polygons: list[np.ndarray] | tuple[np.ndarray, ...]):
        self.polygons = [np.asarray(p, dtype=float) for p in polygons]
        self.edges = polygon_edges(self.polygons)
        self.offsets = np.cumsum([0] + [len(p) for p in self.polygons[:-1]]).astype(int)
        self._a = self.edges[:, 0]
        self._e = self.edges[:, 1] - self._a
        self._ee = np.maximum((self._e * self._e).sum(-1), _EPS)
        self._owner = np.repeat(np.arange(len(self.polygons)), [len(p) for p in self.polygons])
        # Single-point queries go to a static pymunk space: one C call beats a dozen small numpy ops.
        self._space = pymunk.Space()
        for poly in self.polygons:
            self._space.add(pymunk.Poly(self._space.static_body, [tuple(v) for v in poly]))
        self._filter = pymunk.ShapeFilter()

    def near(self, point: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
        """Nearest surface point of every obstacle within max_distance of one point: ((n, 2), (n,)).

        Distances are negative inside an obstacle.
        """
        hits = self._space.point_query((float(point[0]), float(point[1])), max_distance, self._filter)
        if not hits:
            return np.zeros((0, 2)), np.zeros(0)
        return np.array([(h.point.x, h.point.y) for h in hits]), np.array([h.distance for h in hits])

    def nearest_within(self, point, max_distance: float) -> tuple[tuple[float, float], float] | None:
        """The nearest obstacle surface point within max_distance of one point and its signed distance."""
        hit = self._space.point_query_nearest((float(point[0]), float(point[1])), max_distance, self._filter)
        return None if hit is None else ((hit.point.x, hit.point.y), hit.distance)

    def distance(self, point: np.ndarray) -> float:
        """Signed distance from one point to the nearest obstacle surface (negative inside; inf if none)."""
        hit = self._space.point_query_nearest((float(point[0]), float(point[1])), np.inf, self._filter)
        return math.inf if hit is None else hit.distance

    def __len__(self) -> int:
        return len(self.polygons)

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest boundary point of each polygon to each point and the distance: ((P, N, 2), (P, N))."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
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
