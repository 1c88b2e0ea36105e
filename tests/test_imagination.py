"""The imagined feature schema (actors/imagination.py, common/features.py): its enemy futures are the world's
own dynamics, its routes the world's integrator under the hiding tracker, its prices what the features say,
in real pymunk worlds."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from actors.env import HavenNavEnv
from actors.imagination import Imagination
from actors.policies.route import RoutePolicy
from actors.rollout import policy_env, run_episode
from actors.tracker import HidingTracker
from actors.world import World
from common.config import EnvConfig, TrackerConfig, WorldConfig
from common.features import VIA_SEEN, VIA_TIME, VIA_TIMES, Imagined, candidate_features, imagined_features
from common.geometry import EnemyState, Obstacles

IMAGINED = dataclasses.replace(EnvConfig(), candidates=dataclasses.replace(EnvConfig().candidates, features="imagined"))


def _every(world: World) -> int:
    return round((VIA_TIMES[1] - VIA_TIMES[0]) / world.cfg.dt)


def test_one_draw_from_the_worlds_own_generator_is_the_worlds_enemy_future():
    # The world turns every enemy by one normal draw per step, in enemy order; one imagined draw from a copy of
    # its generator takes the same numbers in the same order, so it must walk the enemies exactly as the world.
    world = World(WorldConfig(), 4, 2)
    imagination = Imagination(TrackerConfig(), world.cfg, world.obstacles, 24, 1, copy.deepcopy(world.rng))
    tracks, headings = imagination.enemy_futures(world.enemies)
    assert tracks.shape == (1, len(VIA_TIMES), world.enemies.count, 2) and headings.shape == tracks.shape[:3]
    every = _every(world)
    for k in range(1, every * len(VIA_TIMES) + 1):
        world.step(np.zeros(2))
        if k % every == 0:
            np.testing.assert_array_equal(tracks[0, k // every - 1], world.enemy_pos)
            np.testing.assert_array_equal(headings[0, k // every - 1], world.enemy_heading)
    # Fresh draws differ from each other (the heading noise), and all start where the enemies are.
    tracks, _ = Imagination(TrackerConfig(), world.cfg, world.obstacles, 24, 3, np.random.default_rng(0)).enemy_futures(world.enemies)
    assert not np.allclose(tracks[0, -1], tracks[1, -1])
    assert np.abs(tracks[:, 0] - world.enemies.pos).max() <= 2 * world.cfg.enemy_speed * world.cfg.dt + 1e-9


def test_imagined_route_is_the_world_driven_by_the_hiding_tracker_when_nothing_is_touched():
    # No enemies: the tracker's plan depends on the agent's state alone, and away from contacts pymunk moves
    # the disc exactly by the shared integrator, so the imagined route is where the world really goes.
    world = World(WorldConfig(n_enemies=(0, 0)), 1, 0)
    hold, steps = 8, 24
    aim = np.array([6.0, 2.0])
    imagination = Imagination(TrackerConfig(), world.cfg, world.obstacles, steps, 2, np.random.default_rng(0))
    points, arrive = imagination.routes(world.position, world.velocity, aim[None], world.goal, world.enemies, world.enemy_velocity, hold)
    tracker = HidingTracker()
    every, contact = _every(world), False
    for k in range(1, steps + 1):
        world.step(tracker(world, aim if k <= hold else world.goal))
        contact |= world.collision_steps > 0
        if k % every == 0:
            np.testing.assert_allclose(points[0, k // every - 1], world.position, atol=1e-9)
    assert not contact
    # After the simulated steps the route goes straight on at the speed cap and arrives when it gets there.
    rest = world.goal - world.position
    left = float(np.hypot(*rest))
    assert arrive[0] == pytest.approx(steps * world.cfg.dt + left / world.cfg.v_max)
    t = np.asarray(VIA_TIMES)
    on = (t > steps * world.cfg.dt) & (t <= arrive[0])
    travelled = np.hypot(*(points[0, on] - world.position).T)
    np.testing.assert_allclose(travelled, world.cfg.v_max * (t[on] - steps * world.cfg.dt), atol=1e-9)


def test_a_route_that_reaches_the_goal_stops_there_and_says_when():
    world = World(WorldConfig(n_enemies=(0, 0), n_obstacles=(0, 0)), 0, 0)
    imagination = Imagination(TrackerConfig(), world.cfg, world.obstacles, 120, 1, np.random.default_rng(0))
    start = world.goal - np.array([2.0, 0.0])
    points, arrive = imagination.routes(start, np.zeros(2), world.goal[None], world.goal, world.enemies, world.enemy_velocity, 8)
    assert 2.0 / world.cfg.v_max < arrive[0] < 6.0
    after = np.asarray(VIA_TIMES) >= arrive[0]
    assert after.any() and np.ptp(points[0, after], axis=0).max() == 0.0
    assert np.hypot(*(points[0, -1] - world.goal)) <= world.cfg.goal_radius


def test_plan_many_plans_each_agent_as_plan_does():
    world = World(WorldConfig(), 3, 1)
    tracker = HidingTracker()
    tracker.bind(world.cfg, world.obstacles)
    rng = np.random.default_rng(5)
    positions = rng.uniform(1.0, 19.0, (6, 2))
    velocities = rng.uniform(-0.7, 0.7, (6, 2))
    targets = rng.uniform(1.0, 19.0, (6, 2))
    many = tracker.plan_many(positions, velocities, targets, world.enemies, world.enemy_velocity)
    one = [tracker.plan(p, v, t, world.enemies, world.enemy_velocity) for p, v, t in zip(positions, velocities, targets)]
    np.testing.assert_array_equal(many, np.array(one))


def test_imagined_prices_count_the_seconds_seen_before_arrival_averaged_over_draws():
    # One enemy at the origin looking along +x, two routes standing still: one in its cone, one behind it.
    T = len(VIA_TIMES)
    enemies = EnemyState(np.zeros((1, 2)), np.zeros(1), np.array([np.pi / 2]), 5.0, 0.0)
    points = np.stack([np.full((T, 2), [3.0, 0.0]), np.full((T, 2), [-3.0, 0.0])])
    still = np.zeros((2, T, 1, 2))
    turned = np.stack([np.zeros((T, 1)), np.full((T, 1), np.pi)])  # draw 1 looks along +x, draw 2 along -x
    imagined = Imagined(np.array([1, 3]), points, np.array([4.0, 20.0]), still, turned)
    out = imagined_features(imagined, 5, enemies, np.zeros((0, 2, 2)))
    step = VIA_TIMES[1] - VIA_TIMES[0]
    seen_before_4 = sum(t <= 4.0 for t in VIA_TIMES) * step
    np.testing.assert_allclose(out[1], [0.5 * seen_before_4, 4.0])  # seen in one draw of two, until it arrives
    np.testing.assert_allclose(out[3], [0.5 * T * step, 20.0])
    assert np.all(out[[0, 2, 4]] == 0), "slots not imagined stay zero"
    # An obstacle between them hides the first route.
    wall = Obstacles([np.array([[1.0, -1.0], [1.5, -1.0], [1.5, 1.0], [1.0, 1.0]])])
    assert imagined_features(imagined, 5, enemies, wall)[1, 0] == 0.0


def test_env_with_the_imagined_schema_is_reproducible_and_route_reads_it():
    env = HavenNavEnv(IMAGINED)
    obs, info = env.reset(options={"map_seed": 6, "episode_seed": 1})
    assert obs["obs"].shape == (9, 3, 23) and env.observation_space.contains(obs)
    valid = env.cands.mask
    f = env.features
    assert np.isfinite(f).all() and (f[valid, VIA_SEEN] >= 0).all() and (f[valid, VIA_SEEN] <= 15).all()
    assert (f[valid, VIA_TIME] > 0).all() and np.all(f[~valid, VIA_SEEN:] == 0)
    # The goal's imagined route is no faster than the straight line into the goal's disc at the speed cap.
    w = IMAGINED.world
    assert f[0, VIA_TIME] >= (f[0, 6] - w.goal_radius) / w.v_max - 1e-6
    again = HavenNavEnv(IMAGINED)
    again.reset(options={"map_seed": 6, "episode_seed": 1})
    np.testing.assert_array_equal(again.features, f)  # the enemy draws are seeded by the episode
    policy = RoutePolicy(features="imagined")
    metrics = run_episode(policy, True, policy_env(policy, EnvConfig()), 6, 1)
    assert metrics == run_episode(policy, True, policy_env(policy, EnvConfig()), 6, 1)
    assert metrics["success"] == 1.0


def test_the_imagined_schema_needs_its_routes():
    env = HavenNavEnv(IMAGINED)
    env.reset(options={"map_seed": 0, "episode_seed": 0})
    w = env.world
    with pytest.raises(ValueError, match="imagined routes"):
        candidate_features(w.position, w.velocity, w.goal, env.cands, w.enemies, w.obstacles, False, "imagined", w.enemy_velocity)
    with pytest.raises(ValueError, match="imagine_steps"):
        Imagination(TrackerConfig(), w.cfg, w.obstacles, 0, 1, np.random.default_rng(0))
