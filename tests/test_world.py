"""actors/world.py: the pymunk world, its enemies, collisions and per-episode metrics (SPEC sections 1 and 5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from actors.policies.pf_fov import PotentialFieldPolicy
from actors.world import World, WorldMap, generate_map
from common.config import WorldConfig
from common.geometry import EnemyState, points_in, seen_by, visibility_polygons
from tests.test_geometry import reference_seen

SQUARE = np.array([[2.0, -1.0], [3.0, -1.0], [3.0, 1.0], [2.0, 1.0]])


def open_world(obstacles=(SQUARE,), **overrides) -> World:
    """A hand-built world: agent at the origin, no enemies unless asked."""
    cfg = WorldConfig(**{"start": (0.0, 0.0), "goal": (10.0, 0.0), "n_enemies": (0, 0), **overrides})
    return World(cfg, 0, 0, WorldMap(tuple(obstacles), cfg.bounds))


def run_pf(world: World, max_steps: int | None = None) -> World:
    policy = PotentialFieldPolicy()
    policy.reset(world)
    while not world.done and (max_steps is None or world.t < max_steps):
        world.step(policy.command(world))
    return world


# -- maps ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("counts", [(6, 6), (4, 10)])
def test_generated_maps_follow_the_spec(counts):
    cfg = WorldConfig(n_obstacles=counts)
    sizes = set()
    for seed in range(25):
        world_map = generate_map(cfg, seed)
        assert counts[0] <= len(world_map.obstacles) <= counts[1]
        sizes.add(len(world_map.obstacles))
        shapes = [Polygon(p) for p in world_map.obstacles]
        x0, y0, x1, y1 = cfg.bounds
        for poly, shape in zip(world_map.obstacles, shapes, strict=True):
            assert 3 <= len(poly) <= 5
            assert shape.is_valid and shape.exterior.is_ccw
            assert shape.convex_hull.area == pytest.approx(shape.area)  # convex
            assert poly[:, 0].min() >= x0 and poly[:, 0].max() <= x1 and poly[:, 1].min() >= y0 and poly[:, 1].max() <= y1
            # Vertices on a circle of radius r in [0.5, 2.0]: the polygon fits in a 4 m disc, spans > 0.5 m.
            assert 0.5 <= np.hypot(*(poly - poly.mean(axis=0)).T).max() <= 2 * 2.0
            for keep_clear in (cfg.start, cfg.goal):
                assert shape.distance(Point(keep_clear)) >= cfg.start_goal_clearance
        for i in range(len(shapes)):
            for j in range(i):
                assert shapes[i].distance(shapes[j]) >= 2 * cfg.agent_radius  # the agent fits between
        np.testing.assert_allclose(world_map.centroids, [s.centroid.coords[0] for s in shapes], atol=1e-9)
    if counts[0] != counts[1]:
        assert len(sizes) > 2
    same = generate_map(cfg, 3)
    assert all(np.array_equal(a, b) for a, b in zip(same.obstacles, generate_map(cfg, 3).obstacles, strict=True))
    assert not np.array_equal(generate_map(cfg, 3).obstacles[0], generate_map(cfg, 4).obstacles[0])


# -- the agent: integrator, speed cap, collisions ------------------------------------------------------
def test_smoothing_and_one_step_lag():
    world = open_world(obstacles=())
    world.step(np.array([0.5, 0.0]))
    # v <- beta v + (1 - beta) u; pymunk moves with the velocity from before the step.
    assert world.velocity.tolist() == pytest.approx([0.05, 0.0])
    assert world.xy == (0.0, 0.0)
    world.step(np.array([0.5, 0.0]))
    assert world.velocity.tolist() == pytest.approx([0.9 * 0.05 + 0.05, 0.0])
    assert world.xy == pytest.approx((0.05 * world.cfg.dt, 0.0))


def test_speed_cap():
    world = open_world(obstacles=())
    last = world.position
    for _ in range(30):
        world.step(np.array([100.0, 60.0]))
        assert np.hypot(*world.velocity) <= world.cfg.v_max + 1e-12
        assert np.hypot(*(world.position - last)) <= world.cfg.v_max * world.cfg.dt + 1e-12
        last = world.position
    assert np.hypot(*world.velocity) == pytest.approx(world.cfg.v_max)


@pytest.mark.parametrize("bad", [np.array([np.nan, 0.0]), np.array([1.0, 2.0, 3.0]), "fast", [np.inf, 1.0]])
def test_bad_commands_raise(bad):
    world = open_world(obstacles=())
    with pytest.raises(ValueError, match="command"):
        world.step(bad)
    world.step([0.3, 0.1])  # a plain list is fine


def test_collision_is_sticky_and_counted():
    world = open_world()
    results = [world.step(np.array([2.0, 0.0])) for _ in range(16)]
    first = next(i for i, r in enumerate(results) if r.collision)
    assert not any(r.collision for r in results[:first])
    assert all(r.collision for r in results[first:])  # pushing on: in contact every step
    assert world.collided and world.collision_steps == len(results) - first
    assert world.position[0] < SQUARE[0, 0]  # pymunk keeps the disc out of the obstacle
    assert not world.done  # the authors' code lets the episode go on
    count = world.collision_steps
    backing = [world.step(np.array([-2.0, 0.0])) for _ in range(8)]
    assert not backing[-1].collision
    assert world.collided  # sticky
    assert world.collision_steps <= count + 1
    assert world.metrics()["collision"] == 1.0 and world.metrics()["collision_steps"] == world.collision_steps


def test_walls_collide_too():
    world = open_world(obstacles=(), start=(13.0, 0.0))
    for _ in range(16):
        world.step(np.array([2.0, 0.0]))
        assert world.position[0] < world.cfg.bounds[2]
    assert world.collided


def test_end_on_collision_terminates():
    world = open_world(end_on_collision=True)
    for _ in range(40):
        result = world.step(np.array([2.0, 0.0]))
        if result.collision:
            break
    assert result.collision and result.terminated and not result.truncated and not result.reached_goal
    assert world.done
    m = world.metrics()
    assert m["success"] == 0.0 and math.isnan(m["time_to_goal"]) and m["collision"] == 1.0
    with pytest.raises(RuntimeError):
        world.step(np.zeros(2))


# -- episode ends and metrics ----------------------------------------------------------------------------
def test_success_metrics():
    world = run_pf(open_world(obstacles=(), goal=(4.0, 3.0)))
    m = world.metrics()
    assert world.success and m["success"] == 1.0
    assert math.dist(world.position, world.goal) <= world.cfg.goal_radius
    assert m["time_to_goal"] == pytest.approx(world.t * world.cfg.dt)
    assert m["steps"] == world.t
    assert m["exposure"] == 0.0 and m["exposure_fraction"] == 0.0
    assert 4.0 <= m["path_length"] <= 5.0 + 1e-9  # 5 m away, success within 1 m


def test_truncation_is_not_termination():
    world = open_world(obstacles=(), max_steps=30)
    results = [world.step(np.zeros(2)) for _ in range(30)]
    assert not any(r.truncated for r in results[:-1])
    assert results[-1].truncated and not results[-1].terminated
    assert world.done and not world.success
    m = world.metrics()
    assert math.isnan(m["time_to_goal"]) and m["success"] == 0.0 and m["steps"] == 30
    assert m["path_length"] == 0.0
    with pytest.raises(RuntimeError):
        world.step(np.zeros(2))


def test_metrics_recomputed_from_the_trace():
    world = run_pf(World(WorldConfig(), 4, 2), max_steps=150)
    cfg = world.cfg
    traj = np.asarray(world.trajectory)
    assert len(traj) == world.t + 1 and len(world.exposed_trace) == world.t + 1
    np.testing.assert_array_equal(traj[0], cfg.start)
    m = world.metrics()
    assert m["path_length"] == pytest.approx(np.hypot(*np.diff(traj, axis=0).T).sum())
    exposed = int(np.sum(world.exposed_trace[1:]))  # the start is not a step
    assert exposed > 0, "the seeds should give some exposure"
    assert m["exposure"] == pytest.approx(exposed * cfg.dt)
    assert m["exposure_fraction"] == pytest.approx(exposed / world.t)
    clearance = min(world.obstacles.distance(p) for p in traj) - cfg.agent_radius
    assert m["min_clearance"] == pytest.approx(clearance)


# -- enemies and exposure ----------------------------------------------------------------------------------
def test_enemies_move_as_specified():
    cfg = WorldConfig(n_enemies=(7, 7))
    for episode_seed in range(3):
        world = World(cfg, 2, episode_seed)
        assert world.enemies.count == 7
        assert np.all(np.hypot(*(world.enemy_pos - cfg.start).T) >= cfg.enemy_spawn_clearance)
        assert world.obstacles.signed_distance(world.enemy_pos).min() >= 0.5
        ap = world.enemy_aperture - math.radians(cfg.fov_aperture_deg)
        assert np.all(np.abs(ap) <= cfg.fov_aperture_jitter) and ap.std() > 0
        x0, y0, x1, y1 = cfg.bounds
        for _ in range(300):
            before = world.enemy_pos.copy()
            world.step(np.zeros(2))
            step = np.hypot(*(world.enemy_pos - before).T)
            assert np.all(step <= cfg.enemy_speed * cfg.dt + 1e-12)
            assert np.all((world.enemy_pos >= [x0, y0]) & (world.enemy_pos <= [x1, y1]))
            assert world.obstacles.signed_distance(world.enemy_pos).min() >= 0.0
        # Most steps are a full stride at constant speed (bounces and turn-arounds are the exception).
        assert np.mean(np.isclose(step, cfg.enemy_speed * cfg.dt)) > 0.5
        np.testing.assert_allclose(np.hypot(*world.enemy_velocity.T), cfg.enemy_speed)


def test_exposure_every_step_matches_brute_force():
    world = World(WorldConfig(), 1, 0)
    shapes = [Polygon(p) for p in world.map.obstacles]
    policy = PotentialFieldPolicy()
    policy.reset(world)
    seen_steps = 0
    while not world.done and world.t < 200:
        result = world.step(policy.command(world))
        ref = reference_seen(world.position, world.enemies, shapes)
        assert result.seen == bool(ref.any())
        assert world.seeing.tolist() == np.flatnonzero(ref).tolist()
        assert world.exposed_trace[-1] == result.seen
        seen_steps += result.seen
    assert seen_steps > 0


def test_what_the_world_reports_about_enemies_is_their_state_now():
    """Candidates, features and the controller read the enemies, their visibility polygons and the union
    through the world: after every step each must match a fresh computation from the enemies' poses now
    (a stale one would mask candidates and steer by FoVs that have moved on)."""
    world = World(WorldConfig(), 5, 1)
    cfg = world.cfg
    pts = np.random.default_rng(0).uniform(-5, 15, (400, 2))
    inside_before = None
    changed = 0
    poses = []
    for _ in range(8):
        poses.append((world.enemy_pos.copy(), world.enemy_heading.copy()))
        polys, union = world.visibility()
        now = EnemyState(world.enemy_pos.copy(), world.enemy_heading.copy(), world.enemy_aperture, cfg.fov_range,
                         cfg.ring_range)
        inside = points_in(visibility_polygons(now, world.ray_edges, cfg.n_rays), pts)
        assert np.array_equal(points_in(polys, pts), inside) and np.array_equal(points_in(union, pts), inside)
        np.testing.assert_array_equal(world.enemies.pos, now.pos)
        assert np.array_equal(seen_by(world.position, world.enemies, world.obstacle_edges)[0].nonzero()[0], world.seeing)
        changed += inside_before is not None and not np.array_equal(inside, inside_before)
        inside_before = inside
        world.step(np.zeros(2))
    assert changed > 0  # the FoVs did move, so a stale answer would have shown
    # The trace renders draw from holds each step's poses as they were.
    for (pos, heading), (traced_pos, traced_heading) in zip(poses, world.enemy_trace, strict=False):
        np.testing.assert_array_equal(traced_pos, pos)
        np.testing.assert_array_equal(traced_heading, heading)
    assert len(world.enemy_trace) == world.t + 1


# -- determinism ----------------------------------------------------------------------------------------
def episode(map_seed: int, episode_seed: int, cfg: WorldConfig | None = None) -> World:
    return run_pf(World(cfg or WorldConfig(), map_seed, episode_seed), max_steps=120)


def test_same_seeds_same_episode_bit_for_bit():
    a, b = episode(7, 3), episode(7, 3)
    assert [tuple(p) for p in a.trajectory] == [tuple(p) for p in b.trajectory]
    assert a.exposed_trace == b.exposed_trace
    assert a.enemy_pos.tolist() == b.enemy_pos.tolist() and a.enemy_heading.tolist() == b.enemy_heading.tolist()
    np.testing.assert_equal(a.metrics(), b.metrics())
    assert a.rng.random() == b.rng.random()  # the episode's generator is in the same state too


def test_episode_seed_changes_enemies_not_the_map():
    cfg = WorldConfig()
    a, b = World(cfg, 7, 3), World(cfg, 7, 4)
    assert all(np.array_equal(p, q) for p, q in zip(a.map.obstacles, b.map.obstacles, strict=True))
    assert not np.array_equal(a.enemy_pos, b.enemy_pos)
    assert not np.array_equal(a.enemy_heading, b.enemy_heading)
    c = World(cfg, 8, 3)
    assert not np.array_equal(a.map.obstacles[0], c.map.obstacles[0])
    many = World(dataclasses.replace(cfg, n_enemies=(3, 7)), 7, 5)
    assert 3 <= many.enemies.count <= 7
