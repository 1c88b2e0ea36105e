"""common/geometry.py against brute-force references built from shapely (SPEC section 1's sensing model)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from common.geometry import (
    EnemyState,
    HeadingHypotheses,
    Obstacles,
    box_edges,
    cast_rays,
    enemies_seeing,
    in_field_of_view,
    points_in,
    seen_by,
    seen_by_tracks,
    segments_blocked,
    visibility_polygon,
    visibility_polygons,
    visibility_union,
)

FOV, RING = 5.0, 1.5


def random_convex(rng: np.random.Generator, centre: np.ndarray, radius: float) -> np.ndarray:
    """A counter-clockwise convex polygon: the hull of random points in a disc."""
    pts = centre + rng.uniform(-radius, radius, (8, 2))
    hull = shapely.convex_hull(shapely.multipoints(pts))
    coords = np.asarray(shapely.geometry.polygon.orient(hull, 1.0).exterior.coords)[:-1]
    return coords


def random_scene(seed: int, n_obstacles: int = 5, n_enemies: int = 4):
    """Obstacles (non-overlapping discs' hulls) in a 14 x 14 m box and enemies outside every obstacle."""
    rng = np.random.default_rng(seed)
    polys: list[np.ndarray] = []
    while len(polys) < n_obstacles:
        c, r = rng.uniform(-5, 5, 2), rng.uniform(0.6, 1.8)
        if all(np.hypot(*(c - p.mean(axis=0))) > r + 2.0 for p in polys):
            polys.append(random_convex(rng, c, r))
    obstacles = Obstacles(polys)
    shapes = [Polygon(p) for p in polys]
    pos = []
    while len(pos) < n_enemies:
        p = rng.uniform(-6, 6, 2)
        if not any(s.distance(Point(p)) < 0.3 for s in shapes):
            pos.append(p)
    enemies = EnemyState(
        np.array(pos), rng.uniform(-np.pi, np.pi, n_enemies), rng.uniform(0.5, 2.5, n_enemies), FOV, RING
    )
    return obstacles, shapes, enemies


def reference_seen(point: np.ndarray, enemies: EnemyState, shapes: list[Polygon]) -> np.ndarray:
    """(M,) brute force: distance and bearing by hand, line of sight = the segment's interior meets no
    obstacle's interior (shapely DE-9IM)."""
    out = np.zeros(enemies.count, dtype=bool)
    for m in range(enemies.count):
        dx, dy = point - enemies.pos[m]
        dist = math.hypot(dx, dy)
        off = abs((math.atan2(dy, dx) - enemies.heading[m] + math.pi) % (2 * math.pi) - math.pi)
        in_view = dist <= enemies.ring_range or (dist <= enemies.fov_range and off <= enemies.aperture[m] / 2)
        if in_view:
            line = LineString([enemies.pos[m], point])
            out[m] = not any(line.relate_pattern(s, "T********") for s in shapes)
    return out


def brute_force_visible(points: np.ndarray, enemy: int, enemies: EnemyState, shapes: list[Polygon]) -> np.ndarray:
    """(P,) what one enemy sees, vectorized: by-hand sector/ring test, then shapely line-of-sight."""
    rel = points - enemies.pos[enemy]
    dist = np.hypot(rel[:, 0], rel[:, 1])
    off = np.abs((np.arctan2(rel[:, 1], rel[:, 0]) - enemies.heading[enemy] + np.pi) % (2 * np.pi) - np.pi)
    view = (dist <= enemies.ring_range) | ((dist <= enemies.fov_range) & (off <= enemies.aperture[enemy] / 2))
    out = np.zeros(len(points), dtype=bool)
    idx = np.flatnonzero(view)
    if len(idx):
        starts = np.broadcast_to(enemies.pos[enemy], (len(idx), 2))
        lines = shapely.linestrings(np.stack([starts, points[idx]], axis=1))
        blocked = np.zeros(len(idx), dtype=bool)
        for s in shapes:
            blocked |= shapely.relate_pattern(lines, s, "T********")
        out[idx] = ~blocked
    return out


# -- seen_by -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_seen_by_matches_brute_force_on_random_scenes(seed):
    obstacles, shapes, enemies = random_scene(seed)
    rng = np.random.default_rng(100 + seed)
    # Points near the enemies, so every case (sector, ring, occluded, outside) occurs often.
    pts = enemies.pos[rng.integers(0, enemies.count, 600)] + rng.uniform(-5.5, 5.5, (600, 2))
    ref = np.array([reference_seen(p, enemies, shapes) for p in pts])
    assert 0.05 < ref.mean() < 0.6, "scene should mix seen and unseen pairs"
    vectorized = seen_by(pts, enemies, obstacles.edges)
    assert np.array_equal(vectorized, ref)
    # The plain-float path (small queries with an Obstacles) must agree bit for bit.
    scalar = np.array([seen_by(p, enemies, obstacles)[0] for p in pts])
    assert np.array_equal(scalar, ref)
    assert np.array_equal(seen_by(pts, enemies, obstacles), ref)  # large query with Obstacles: vectorized
    assert list(enemies_seeing(pts[0], enemies, obstacles)) == list(np.flatnonzero(ref[0]))


@pytest.mark.parametrize("seed", range(3))
def test_seen_by_tracks_matches_brute_force_per_time_and_track(seed):
    """The compiled test against moved sensors: per-time headings and per-track apertures, then one heading
    row and one aperture for all, each (time, track) checked as an enemy of its own by the brute force."""
    obstacles, shapes, enemies = random_scene(seed, n_enemies=3)
    rng = np.random.default_rng(200 + seed)
    T, M = 3, enemies.count
    tracks = enemies.pos[None] + rng.uniform(-1.5, 1.5, (T, M, 2))
    while (inside := obstacles.signed_distance(tracks.reshape(-1, 2)) < 0.3).any():  # sensors stay outside
        tracks.reshape(-1, 2)[inside] = enemies.pos[np.flatnonzero(inside) % M]
    headings = enemies.heading[None] + rng.uniform(-0.8, 0.8, (T, M))
    pts = tracks[:, rng.integers(0, M, 150)].transpose(1, 0, 2) + rng.uniform(-5.5, 5.5, (150, T, 2))
    for heads, apertures in ((headings, enemies.aperture), (headings[:1], enemies.aperture[:1])):
        seen = seen_by_tracks(pts, tracks, heads, apertures, enemies, obstacles.edges)
        assert seen.shape == (150, T, M)
        for t in range(T):
            moved = EnemyState(
                tracks[t], heads[min(t, len(heads) - 1)], np.broadcast_to(apertures, (M,)), FOV, RING
            )  # fmt: skip
            ref = np.array([reference_seen(p, moved, shapes) for p in pts[:, t]])
            assert 0.02 < ref.mean() < 0.6, "scene should mix seen and unseen pairs"
            assert np.array_equal(seen[:, t], ref)
    none = seen_by_tracks(pts, tracks[:, :0], headings[:, :0], enemies.aperture[:0], enemies, obstacles.edges)
    assert none.shape == (150, T, 0)


def test_heading_hypotheses_chance_is_the_share_of_tracks_that_see():
    """Each enemy is seen by the share of its tracks that see the point, the enemies independently: against
    the tracks laid out by hand (turned by the drift, walked along the enemy's present motion)."""
    obstacles, _, enemies = random_scene(5, n_enemies=4)
    hypotheses = HeadingHypotheses.after(np.array([3, 10, 25]), (-1.0, 0.0, 1.0), 0.05, 0.2)
    velocity = 0.3 * np.stack([np.cos(enemies.heading), np.sin(enemies.heading)], axis=1)
    rng = np.random.default_rng(6)
    pts = enemies.pos[rng.integers(0, enemies.count, 200)][:, None] + rng.uniform(-5.0, 5.0, (200, 3, 2))
    chance = hypotheses.seen_chance(pts, enemies, velocity, obstacles.edges)
    J = 3
    share = np.zeros((200, 3, enemies.count))
    for j in range(J):
        drift = hypotheses.drift[:, j]  # (T,)
        wx, wy = hypotheses.walk[:, j, 0][:, None], hypotheses.walk[:, j, 1][:, None]  # (T, 1)
        ux, uy = velocity[:, 0] * 0.2, velocity[:, 1] * 0.2  # one step, (M,)
        tracks = enemies.pos[None] + np.stack([ux * wx - uy * wy, uy * wx + ux * wy], axis=-1)  # (T, M, 2)
        heading = enemies.heading[None] + drift[:, None]
        share += seen_by_tracks(pts, tracks, heading, enemies.aperture, enemies, obstacles.edges)
    expected = 1.0 - np.prod(1.0 - share / J, axis=2)
    np.testing.assert_allclose(chance, expected, rtol=0, atol=1e-12)
    assert 0.05 < (chance > 0).mean() < 0.8 and ((chance > 0) & (chance < 1)).any(), "some tracks see, some not"
    none = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), FOV, RING)
    assert not hypotheses.seen_chance(pts, none, np.zeros((0, 2)), obstacles.edges).any()


def sector_probe(heading: float, off: float, dist: float) -> np.ndarray:
    return np.array([[dist * math.cos(heading + off), dist * math.sin(heading + off)]])


@pytest.mark.parametrize("occluders", ["edges", "obstacles"])
def test_sector_and_ring_edges(occluders):
    heading, aperture = 0.7, math.radians(60)
    enemy = EnemyState(np.zeros((1, 2)), np.array([heading]), np.array([aperture]), FOV, RING)
    empty = Obstacles([]) if occluders == "obstacles" else np.zeros((0, 2, 2))
    eps = 1e-6

    def seen(off: float, dist: float) -> bool:
        return bool(seen_by(sector_probe(heading, off, dist), enemy, empty)[0, 0])

    half = aperture / 2
    for side in (-1, 1):
        assert seen(side * (half - eps), 3.0)  # just inside the aperture
        assert not seen(side * (half + eps), 3.0)  # just outside, beyond the ring
        assert seen(side * (half + eps), RING - eps)  # outside the aperture but inside the ring
    assert seen(0.0, FOV - eps) and not seen(0.0, FOV + eps)  # range along the axis
    assert seen(half - eps, FOV - eps) and not seen(half - eps, FOV + eps)
    # The 360 deg ring: all around, up to its range.
    for off in np.linspace(-math.pi, math.pi, 13):
        assert seen(off, RING - eps)
        if abs(off) > half + 1e-3:
            assert not seen(off, RING + eps)


def test_wrapping_apertures():
    """Headings near +-pi (angle wrap) and an aperture wider than 180 deg."""
    for heading in (math.pi - 0.05, -math.pi + 0.05):
        enemy = EnemyState(np.zeros((1, 2)), np.array([heading]), np.array([math.radians(60)]), FOV, RING)
        assert seen_by(sector_probe(heading, 0.5, 3.0), enemy, np.zeros((0, 2, 2)))[0, 0]
        assert seen_by(sector_probe(heading, -0.5, 3.0), enemy, Obstacles([]))[0, 0]
    wide = EnemyState(np.zeros((1, 2)), np.array([0.0]), np.array([math.radians(300)]), FOV, RING)
    assert seen_by(sector_probe(0.0, math.radians(149), 4.0), wide, Obstacles([]))[0, 0]
    assert not seen_by(sector_probe(0.0, math.radians(151), 4.0), wide, Obstacles([]))[0, 0]


def test_occlusion_and_surface_points():
    square = np.array([[2.0, -1.0], [3.0, -1.0], [3.0, 1.0], [2.0, 1.0]])
    obstacles = Obstacles([square])
    enemy = EnemyState(np.zeros((1, 2)), np.array([0.0]), np.array([math.radians(90)]), FOV, RING)
    pts = np.array([[4.0, 0.0], [4.0, 2.5], [2.0, 0.3], [1.0, 0.0], [3.5, 0.05]])
    expected = [False, True, True, True, False]  # behind, beside, on the near face, in front, behind
    assert seen_by(pts, enemy, obstacles)[:, 0].tolist() == expected
    assert seen_by(pts, enemy, obstacles.edges)[:, 0].tolist() == expected
    assert in_field_of_view(pts, enemy)[:, 0].all()  # all in view: only occlusion differs
    no_enemies = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), FOV, RING)
    assert seen_by(pts, no_enemies, obstacles).shape == (5, 0)


def test_segments_blocked_agrees_with_obstacles_blocked_and_shapely():
    obstacles, shapes, _ = random_scene(7)
    rng = np.random.default_rng(8)
    p, q = rng.uniform(-7, 7, (400, 2)), rng.uniform(-7, 7, (400, 2))
    vec = segments_blocked(p, q, obstacles.edges)
    scalar = np.array([obstacles.blocked(*a, *b) for a, b in zip(p.tolist(), q.tolist(), strict=True)])
    lines = shapely.linestrings(np.stack([p, q], axis=1))
    ref = np.zeros(len(p), dtype=bool)
    for s in shapes:
        ref |= shapely.relate_pattern(lines, s, "T********")
    # End points inside an obstacle cross its boundary, which is what blocks: exclude those pairs.
    inside = obstacles.inside(p).any(axis=1) | obstacles.inside(q).any(axis=1)
    assert 0.2 < ref[~inside].mean() < 0.9
    assert np.array_equal(vec, scalar)
    assert np.array_equal(vec[~inside], ref[~inside])


# -- rays and visibility polygons ------------------------------------------------------------------------
def test_cast_rays_against_shapely():
    obstacles, shapes, _ = random_scene(3)
    edges = np.concatenate([obstacles.edges, box_edges((-7, -7, 7, 7))])
    boundary = shapely.union_all([s.exterior for s in shapes] + [Polygon([(-7, -7), (7, -7), (7, 7), (-7, 7)]).exterior])
    rng = np.random.default_rng(4)
    for origin in rng.uniform(-6, 6, (6, 2)):
        if any(s.contains(Point(origin)) for s in shapes):
            continue
        angles = rng.uniform(-np.pi, np.pi, 40)
        dist = cast_rays(origin, angles, 6.0, edges)
        for a, d in zip(angles, dist, strict=True):
            ray = LineString([origin, origin + 6.0 * np.array([math.cos(a), math.sin(a)])])
            hit = ray.intersection(boundary)
            expected = 6.0 if hit.is_empty else min(6.0, Point(origin).distance(hit))
            assert d == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_visibility_polygon_area_and_membership_vs_brute_force(seed):
    obstacles, shapes, enemies = random_scene(seed, n_obstacles=6)
    walls = (-7.0, -7.0, 7.0, 7.0)
    edges = np.concatenate([obstacles.edges, box_edges(walls)])
    wall_shapes = [
        Polygon([(-9, -9), (9, -9), (9, -7), (-9, -7)]), Polygon([(-9, 7), (9, 7), (9, 9), (-9, 9)]),
        Polygon([(-9, -9), (-7, -9), (-7, 9), (-9, 9)]), Polygon([(7, -9), (9, -9), (9, 9), (7, 9)]),
    ]  # fmt: skip
    rng = np.random.default_rng(50 + seed)
    polys = visibility_polygons(enemies, edges)
    for m, poly in enumerate(polys):
        assert poly.is_valid and poly.geom_type == "Polygon"
        lo = enemies.pos[m] - FOV
        n = 20_000
        pts = lo + rng.uniform(0, 2 * FOV, (n, 2))
        truth = brute_force_visible(pts, m, enemies, shapes + wall_shapes)
        box_area = (2 * FOV) ** 2
        mc_area = truth.mean() * box_area
        sigma = box_area * math.sqrt(max(truth.mean() * (1 - truth.mean()), 1e-6) / n)
        # Ray discretization (0.5 deg sector, ~10 deg ring spacing) misses slivers at shadow edges.
        assert poly.area == pytest.approx(mc_area, abs=4 * sigma + 0.03 * mc_area)
        inside = shapely.intersects_xy(poly, pts[:, 0], pts[:, 1])
        margin = shapely.distance(poly.boundary, shapely.points(pts))
        clear = margin > 0.3  # farther from the boundary than a ring gap can cut a corner
        assert clear.sum() > n / 2
        assert np.array_equal(inside[clear], truth[clear])
        # The same answer from the single-enemy call.
        one = visibility_polygon(enemies.pos[m], enemies.heading[m], enemies.aperture[m], FOV, RING, edges)
        assert one.equals_exact(poly, 0.0)


def test_visibility_polygon_open_field_areas():
    """No obstacles: the sector plus the ring outside it, within the discretization's chord error."""
    for aperture in (math.radians(60), 1.2, math.radians(200)):
        poly = visibility_polygon(np.zeros(2), 0.3, aperture, FOV, RING, np.zeros((0, 2, 2)))
        exact = aperture / 2 * FOV**2 + (math.pi - aperture / 2) * RING**2
        assert poly.is_valid
        assert poly.area == pytest.approx(exact, rel=0.01)
        assert poly.area < exact  # inscribed: chords lie inside the arcs
    full = visibility_polygon(np.zeros(2), 0.3, 2 * math.pi, FOV, RING, np.zeros((0, 2, 2)))
    assert full.is_valid and full.area == pytest.approx(math.pi * FOV**2, rel=0.01)
    blind = visibility_polygon(np.zeros(2), 0.3, 0.0, FOV, RING, np.zeros((0, 2, 2)))
    assert blind.is_valid and blind.area == pytest.approx(math.pi * RING**2, rel=0.03)


def test_visibility_polygons_stay_valid_against_walls_and_corners():
    """Rays that graze a wall at the aperture edges once folded the boundary onto itself."""
    edges = box_edges((-5.0, -5.0, 15.0, 15.0))
    for pos in ([0.0, 14.6], [14.7, 14.8], [-4.9, 3.0], [5.0, -4.99]):
        headings = np.linspace(-np.pi, np.pi, 360, endpoint=False)
        enemies = EnemyState(
            np.tile(pos, (len(headings), 1)), headings, np.full(len(headings), math.radians(60) + 0.05), FOV, RING
        )
        polys = visibility_polygons(enemies, edges)
        assert all(shapely.is_valid(polys))
        box = Polygon([(-5, -5), (15, -5), (15, 15), (-5, 15)])
        assert all(box.buffer(1e-9).covers(p) for p in polys)


def test_points_in_union_and_polygon_list_agree():
    obstacles, _, enemies = random_scene(11)
    polys = visibility_polygons(enemies, obstacles.edges)
    union = visibility_union(polys)
    pts = np.random.default_rng(1).uniform(-8, 8, (500, 2))
    in_union = points_in(union, pts)
    assert 0.05 < in_union.mean() < 0.8
    assert np.array_equal(points_in(polys, pts), in_union)
    assert not points_in(visibility_union([]), pts).any()
    assert not points_in([], pts).any()
    assert visibility_polygons(EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), FOV, RING), obstacles.edges) == []
    with pytest.raises(ValueError):
        visibility_polygons(enemies, obstacles.edges, n_rays=1)


# -- Obstacles -------------------------------------------------------------------------------------------
def test_obstacle_queries_match_shapely():
    obstacles, shapes, _ = random_scene(5, n_obstacles=6)
    rng = np.random.default_rng(6)
    pts = rng.uniform(-7, 7, (300, 2))
    near_pts, dist = obstacles.nearest(pts)
    ref_dist = np.array([[s.exterior.distance(Point(p)) for s in shapes] for p in pts])
    np.testing.assert_allclose(dist, ref_dist, atol=1e-9)
    # The nearest points lie on each boundary, at the reported distance.
    for j, s in enumerate(shapes):
        on = shapely.distance(s.exterior, shapely.points(near_pts[:, j]))
        np.testing.assert_allclose(on, 0.0, atol=1e-9)
        np.testing.assert_allclose(np.hypot(*(pts - near_pts[:, j]).T), dist[:, j], atol=1e-9)
    inside = obstacles.inside(pts)
    ref_inside = np.array([[s.covers(Point(p)) for s in shapes] for p in pts])
    assert ref_inside.any() and np.array_equal(inside, ref_inside)
    signed = np.where(ref_inside.any(axis=1), -1, 1) * ref_dist.min(axis=1)
    np.testing.assert_allclose(obstacles.signed_distance(pts), signed, atol=1e-9)
    for p, sd, row in zip(pts[:60], signed[:60], ref_dist[:60], strict=True):
        assert obstacles.distance(p) == pytest.approx(sd, abs=1e-9)
        assert obstacles.contains(*p) == (sd < 0)
        # near(): every obstacle whose surface is within 1.2 m, with signed distances.
        ref_near = sorted(d * (-1 if s.covers(Point(p)) else 1) for d, s in zip(row, shapes, strict=True) if d < 1.2)
        close_call = np.any(np.abs(row - 1.2) < 1e-6)
        pts_near, d_near = obstacles.near(p, 1.2)
        if not close_call:
            np.testing.assert_allclose(sorted(d_near), ref_near, atol=1e-9)
            assert pts_near.shape == (len(ref_near), 2)
        hit = obstacles.nearest_within(p, 1.2)
        if ref_near and not close_call:
            assert hit is not None and hit[1] == pytest.approx(min(ref_near), abs=1e-9)
        elif not close_call:
            assert hit is None


def test_empty_and_invalid_obstacles():
    empty = Obstacles([])
    pts = np.zeros((3, 2))
    assert len(empty) == 0
    assert empty.nearest(pts)[1].shape == (3, 0)
    assert empty.inside(pts).shape == (3, 0)
    assert np.isinf(empty.signed_distance(pts)).all()
    assert empty.distance(np.zeros(2)) == math.inf
    assert not empty.blocked(0.0, 0.0, 1.0, 1.0)
    assert empty.near(np.zeros(2), 5.0)[0].shape == (0, 2)
    with pytest.raises(ValueError):
        Obstacles([np.array([[0.0, 0.0], [1.0, 0.0]])])
    with pytest.raises(ValueError):
        Obstacles([np.array([[0.0, 0.0], [1.0, np.nan], [0.0, 1.0]])])
