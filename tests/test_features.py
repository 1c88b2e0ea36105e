"""common/candidates.py and common/features.py on hand-built scenes: the paper's candidate masking rules, the
16-D features, the k-step history (SPEC section 2). The default's cover candidates and exposure features
are in tests/test_cover.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon, box
from shapely.ops import nearest_points

from common.candidates import centroids, obstacle_candidates
from common.config import EnvConfig, paper_env
from common.features import FEATURE_NAMES, N_FEATURES, NO_ENEMY_DISTANCE, History, candidate_features
from common.geometry import EnemyState, Obstacles, visibility_polygons

CFG = paper_env(EnvConfig()).candidates
RADIUS = 0.3
PUSH = RADIUS + CFG.approach_margin  # approach points sit this far out from the nearest boundary point


def square(cx: float, cy: float, half: float) -> np.ndarray:
    """Counter-clockwise axis-aligned square."""
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def candidates(agent, goal, polys, region=()):
    obstacles = Obstacles(polys)
    return obstacle_candidates(
        np.asarray(agent, float), np.asarray(goal, float), obstacles, centroids(polys), region, CFG, RADIUS
    )


# The masking scene: agent at the origin, goal 10 m east. Listed out of order on purpose.
FAR = square(0.0, -12.0, 0.5)  # farther from the agent than the goal
NEAR_GOAL = square(9.5, 0.6, 0.2)  # within 1 m of the goal: a near-duplicate of it
C = square(4.0, 3.0, 0.5)  # valid
TOO_CLOSE = square(1.5, 1.0, 0.3)  # centroid 1.80 m from the agent
WATCHED = square(3.0, -4.2, 0.5)  # its approach point is watched
DUPLICATE = square(4.9, 3.4, 0.2)  # centroid 0.985 m from C's, and farther from the agent
SCENE = [FAR, NEAR_GOAL, C, TOO_CLOSE, WATCHED, DUPLICATE]


def approach_of(poly: np.ndarray, agent) -> np.ndarray:
    """Nearest boundary point (shapely) pushed out toward the agent."""
    near = np.asarray(nearest_points(Polygon(poly).exterior, Point(agent))[0].coords[0])
    out = np.asarray(agent, float) - near
    return near + out / np.hypot(*out) * PUSH


def test_masking_rules_one_by_one():
    watched = approach_of(WATCHED, (0, 0))
    region = box(*(watched - 0.2), *(watched + 0.2))
    c = candidates((0, 0), (10, 0), SCENE, region)
    # Slot 0 the goal, then obstacles by centroid distance, then padding.
    assert c.obstacle.tolist() == [-1, 3, 2, 4, 5, 1, 0, -1, -1]
    assert c.mask.tolist() == [True, False, True, False, False, False, False, False, False]
    np.testing.assert_array_equal(c.points[0], [10, 0])
    np.testing.assert_array_equal(c.approach[0], [10, 0])  # the goal's approach point is the goal
    np.testing.assert_allclose(c.points[1:7], centroids(SCENE)[[3, 2, 4, 5, 1, 0]])
    np.testing.assert_array_equal(c.points[7:], 0.0)  # padding
    np.testing.assert_array_equal(c.approach[7:], 0.0)
    # Each rule alone: without the watched region WATCHED is valid, the others stay masked.
    free = candidates((0, 0), (10, 0), SCENE)
    assert free.mask.tolist() == [True, False, True, True, False, False, False, False, False]
    # The duplicate is masked only because C comes first and is kept.
    alone = candidates((0, 0), (10, 0), [DUPLICATE])
    assert alone.mask.tolist()[:2] == [True, True]
    # A masked earlier candidate does not make a later one a duplicate.
    watch_c = box(*(approach_of(C, (0, 0)) - 0.1), *(approach_of(C, (0, 0)) + 0.1))
    assert candidates((0, 0), (10, 0), [C, DUPLICATE], watch_c).mask.tolist()[:3] == [True, False, True]


def test_fov_mask_is_tested_at_the_approach_point_not_the_centroid():
    centre_only = box(3.6, 2.6, 4.4, 3.4)  # covers C's centroid, not its approach point
    assert candidates((0, 0), (10, 0), [C], centre_only).mask.tolist()[:2] == [True, True]
    # Real enemy visibility polygons: an enemy looking at the approach point masks it.
    target = approach_of(C, (0, 0))
    enemy_pos = target + [-2.0, 0.0]
    enemies = EnemyState(enemy_pos[None], np.array([0.0]), np.array([math.radians(60)]), 5.0, 1.5)
    polys = visibility_polygons(enemies, Obstacles([C]).edges)
    assert polys[0].contains(Point(target))
    assert candidates((0, 0), (10, 0), [C], polys).mask.tolist()[:2] == [True, False]
    # Looking away: valid again.
    away = EnemyState(enemy_pos[None], np.array([math.pi]), np.array([math.radians(60)]), 5.0, 1.5)
    assert candidates((0, 0), (10, 0), [C], visibility_polygons(away, Obstacles([C]).edges)).mask[1]


def test_already_reached_candidates_are_masked():
    """Beside a large obstacle's vertex the centroid is over 2 m away but the approach point is underfoot."""
    big = np.array([[2.5, 0.0], [5.0, -2.0], [5.0, 2.0]])  # centroid (4.17, 0), vertex toward the agent
    here = candidates((2.1, 0.0), (12, 0), [big])
    assert np.hypot(*(here.points[1] - [2.1, 0.0])) > CFG.min_distance
    assert np.hypot(*(here.approach[1] - [2.1, 0.0])) <= CFG.approach_reached
    assert not here.mask[1]
    # A step back, arrival is still ahead: valid.
    back = candidates((1.4, 0.0), (12, 0), [big])
    assert np.hypot(*(back.approach[1] - [1.4, 0.0])) > CFG.approach_reached and back.mask[1]


def test_goal_is_never_masked():
    region = box(8, -2, 12, 2)  # the goal is watched
    c = candidates((9.0, 0.0), (10, 0), [square(4.0, 3.0, 0.5)], region)  # and within 2 m of the agent
    assert c.mask[0]
    assert candidates((10.0, 0.0), (10, 0), [], region).mask.tolist() == [True] + [False] * 8


def test_approach_point_geometry():
    # Facing a side: straight out from the face.
    c = candidates((0.0, 3.0), (10, 3), [C])
    np.testing.assert_allclose(c.approach[1], [3.5 - PUSH, 3.0])
    # Facing a corner: out along the corner-to-agent direction.
    c = candidates((0.0, 0.0), (10, 0), [C])
    corner = np.array([3.5, 2.5])
    np.testing.assert_allclose(c.approach[1], corner - corner / np.hypot(*corner) * PUSH)
    np.testing.assert_allclose(c.approach[1], approach_of(C, (0, 0)))
    assert Obstacles([C]).distance(c.approach[1]) == pytest.approx(PUSH)


def test_at_most_nine_nearest_first():
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    dists = 3.0 + 0.5 * np.arange(12)
    polys = [square(d * math.cos(a), d * math.sin(a), 0.3) for a, d in zip(angles, dists, strict=True)]
    order = np.random.default_rng(0).permutation(12)
    shuffled = [polys[i] for i in order]
    c = candidates((0, 0), (14, 14), shuffled)
    assert c.count == CFG.max_candidates == 9
    listed = c.obstacle[1:]
    assert (listed >= 0).all()
    np.testing.assert_allclose(np.hypot(*c.points[1:].T), dists[:8])  # the 8 nearest, nearest first
    assert sorted(order[listed].tolist()) == list(range(8))
    assert c.mask.all()


def test_features_by_hand():
    obstacle = square(5.0, 2.0, 1.0)  # centroid (5, 2); nearest boundary point to the agent (4, 2)
    agent, vel, goal = np.array([1.0, 2.0]), np.array([0.3, -0.4]), np.array([14.0, 14.0])
    c = candidates(agent, goal, [obstacle])
    np.testing.assert_allclose(c.approach[1], [4.0 - PUSH, 2.0])  # (3.5, 2)
    enemies = EnemyState(
        np.array([[3.5, 6.0], [3.5, -1.0]]),  # 4 m above and 3 m below the approach point, looking at it
        np.array([-math.pi / 2, math.pi / 2]),
        np.full(2, math.radians(60)),
        5.0,
        1.5,
    )
    f = candidate_features(agent, vel, goal, c, enemies, Obstacles([obstacle]), True)
    assert f.shape == (9, N_FEATURES) and f.dtype == np.float32
    d_goal = math.hypot(13, 12)
    goal_row = [1, 2, 0.3, -0.4, 13, 12, d_goal, 14, 14, 13, 12, d_goal, 2, math.hypot(10.5, 8), 0, 1]
    obstacle_row = [1, 2, 0.3, -0.4, 13, 12, d_goal, 5, 2, 4, 0, 4, 2, 3, 2, 1]
    np.testing.assert_allclose(f[0], goal_row, rtol=1e-6)
    np.testing.assert_allclose(f[1], obstacle_row, rtol=1e-6)
    np.testing.assert_array_equal(f[2:], 0.0)  # padding
    # The edge array gives the same numbers; so does a masked (but listed) candidate.
    np.testing.assert_array_equal(candidate_features(agent, vel, goal, c, enemies, Obstacles([obstacle]).edges, True), f)
    masked = candidates(agent, goal, [obstacle], box(3.3, 1.8, 3.7, 2.2))
    assert not masked.mask[1]
    np.testing.assert_array_equal(candidate_features(agent, vel, goal, masked, enemies, Obstacles([obstacle]), True), f)
    # One enemy's line of sight blocked: the obstacle sits between (7, 2) and the approach point.
    blocked = EnemyState(np.array([[7.0, 2.0]]), np.array([math.pi]), np.array([math.radians(60)]), 5.0, 1.5)
    fb = candidate_features(agent, vel, goal, c, blocked, Obstacles([obstacle]), False)
    assert fb[1, 14] == 0 and fb[1, 13] == pytest.approx(3.5) and fb[1, 15] == 0 and fb[1, 12] == 1
    # No enemies at all.
    none = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), 5.0, 1.5)
    fn = candidate_features(agent, vel, goal, c, none, Obstacles([obstacle]), False)
    assert fn[:2, 12].tolist() == [0, 0] and fn[:2, 13].tolist() == [NO_ENEMY_DISTANCE] * 2
    assert fn[:2, 14].tolist() == [0, 0]


def test_feature_names_are_the_spec_order():
    spec = "x, y, vx, vy, gx*-x, gy*-y, d_goal, cx, cy, cx-x, cy-y, d_cand, n_enemy, d_min_enemy, n_vis, seen"
    assert [n.replace("*", "") for n in spec.split(", ")] == list(FEATURE_NAMES)
    assert N_FEATURES == 16


# -- history ----------------------------------------------------------------------------------------
def test_chosen_history_pads_then_remembers_the_chosen():
    rng = np.random.default_rng(0)
    f1, f2, f3, f4 = (rng.standard_normal((9, 16)).astype(np.float32) for _ in range(4))
    h = History(3, "chosen")
    seq, pad = h.build(f1)
    assert seq.shape == (9, 3, 16) and seq.dtype == np.float32
    assert pad.tolist() == [0, 0, 1]
    np.testing.assert_array_equal(seq[:, :2], 0.0)
    np.testing.assert_array_equal(seq[:, 2], f1)
    h.commit(f1[3])
    seq, pad = h.build(f2)
    assert pad.tolist() == [0, 1, 1]
    np.testing.assert_array_equal(seq[:, 0], 0.0)
    np.testing.assert_array_equal(seq[:, 1], np.broadcast_to(f1[3], (9, 16)))  # the same past for every candidate
    np.testing.assert_array_equal(seq[:, 2], f2)
    h.commit(f2[0])
    chosen2 = f2[0].copy()
    f2[0] = 99.0  # committed features are copies
    seq, pad = h.build(f3)
    assert pad.tolist() == [1, 1, 1]
    np.testing.assert_array_equal(seq[:, 0], np.broadcast_to(f1[3], (9, 16)))
    assert not (seq[:, 1] == 99.0).any()
    h.commit(f3[5])
    seq, _ = h.build(f4)  # the oldest falls out
    np.testing.assert_array_equal(seq[:, 0], np.broadcast_to(chosen2, (9, 16)))
    np.testing.assert_array_equal(seq[:, 1], np.broadcast_to(f3[5], (9, 16)))
    h.reset()
    assert h.build(f4)[1].tolist() == [0, 0, 1]


def test_memoryless_and_tile_modes():
    f = np.random.default_rng(1).standard_normal((9, 16)).astype(np.float32)
    one = History(1)
    one.commit(f[2])
    seq, pad = one.build(f)
    assert seq.shape == (9, 1, 16) and pad.tolist() == [1]
    np.testing.assert_array_equal(seq[:, 0], f)
    tile = History(3, "tile")
    tile.commit(f[2])
    seq, pad = tile.build(f)
    assert pad.tolist() == [1, 1, 1]
    for j in range(3):
        np.testing.assert_array_equal(seq[:, j], f)
    with pytest.raises(ValueError):
        History(0)
    with pytest.raises(ValueError):
        History(3, "stack")
