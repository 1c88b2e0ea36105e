"""actors/controller.py: the potential-field controller, term by term and driving the real world."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from actors.controller import PotentialFieldController
from actors.world import World, WorldMap
from common.config import ControllerConfig, WorldConfig
from common.geometry import EnemyState, Obstacles

BOUNDS = (-5.0, -5.0, 15.0, 15.0)
NO_ENEMIES = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), 5.0, 1.5)


def rect(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def slab(p, q, thickness: float = 0.3) -> np.ndarray:
    """A thin counter-clockwise rectangle along p -> q."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    d = (q - p) / np.hypot(*(q - p))
    n = np.array([-d[1], d[0]]) * thickness
    return np.asarray(orient(Polygon([p, q, q + n, p + n]), 1.0).exterior.coords)[:-1]


def drive(obstacles, start, target, steps: int, cfg: ControllerConfig | None = None, enemies=(0, 0)):
    """Run the controller toward `target` in a hand-built world (its own goal far away, so it never ends)."""
    wc = WorldConfig(start=start, goal=(100.0, 100.0), n_enemies=enemies)
    world = World(wc, 0, 0, WorldMap(tuple(obstacles), wc.bounds))
    ctl = PotentialFieldController(cfg or ControllerConfig(), wc.v_max, wc.agent_radius, wc.bounds)
    target = np.asarray(target, float)
    escaped = 0
    for _ in range(steps):
        world.step(ctl.force(world.position, target, world.obstacles, world.enemies, world.enemy_velocity, world.seeing))
        escaped += ctl.escaping
        if math.dist(world.xy, target) < 0.3:
            break
    return world, escaped


def test_reaches_a_goal_in_an_empty_world_and_settles():
    world, _ = drive((), (0.0, 0.0), (6.0, 4.0), 120)
    assert math.dist(world.xy, (6.0, 4.0)) < 0.3
    assert world.t < 60  # 7.2 m at 1 m/s, plus the smoothing's spin-up
    assert not world.collided
    ctl = PotentialFieldController(ControllerConfig(), 1.0, 0.3, BOUNDS)
    # At the target the attraction vanishes; 0.5 m off it is 1 m/s toward it (twice v_max, faded by 0.5).
    assert np.allclose(ctl.attraction(np.array([6.0, 4.0]), np.array([6.0, 4.0])), 0.0)
    np.testing.assert_allclose(ctl.attraction(np.array([5.5, 4.0]), np.array([6.0, 4.0])), [1.0, 0.0])
    np.testing.assert_allclose(ctl.attraction(np.array([0.0, 4.0]), np.array([6.0, 4.0])), [2.0, 0.0])


@pytest.mark.parametrize("target", [(20.0, 5.0), (-10.0, 3.0), (15.0, 5.0), (14.99, 14.99), (5.0, -5.0), (-30.0, -30.0)])
def test_never_leaves_the_bounds(target):
    wc = WorldConfig(start=(5.0, 5.0), goal=(100.0, 100.0), n_enemies=(0, 0))
    world = World(wc, 0, 0, WorldMap((), wc.bounds))
    ctl = PotentialFieldController(ControllerConfig(), wc.v_max, wc.agent_radius, wc.bounds)
    x0, y0, x1, y1 = wc.bounds
    r = wc.agent_radius
    for _ in range(160):
        world.step(ctl.force(world.position, np.asarray(target), world.obstacles, world.enemies, world.enemy_velocity, world.seeing))
        x, y = world.xy
        assert x0 + r <= x <= x1 - r and y0 + r <= y <= y1 - r
    assert not world.collided  # the wall repulsion holds it off the walls
    assert math.dist(world.xy, (5.0, 5.0)) > 3.0  # it did go toward the target


def test_avoids_an_obstacle_in_its_way():
    block = rect(2.0, -1.0, 3.0, 1.2)  # straight across the line to the target, a little lopsided
    world, _ = drive([block], (0.0, 0.0), (6.0, 0.0), 200)
    assert math.dist(world.xy, (6.0, 0.0)) < 0.3
    assert not world.collided and world.min_clearance > 0.1
    traj = np.asarray(world.trajectory)
    beside = traj[(traj[:, 0] > 2.0) & (traj[:, 0] < 3.0)]
    assert len(beside) and np.all((beside[:, 1] > 1.2) | (beside[:, 1] < -1.0))  # it went around


def test_escapes_a_concave_trap():
    # Two slabs forming a V that opens toward the agent, the target behind its apex: a local minimum.
    trap = [slab((2.95, 1.05), (4.0, 0.1)), slab((4.0, -0.1), (2.95, -1.05))]
    start, target = (0.0, 0.3), (7.0, 0.0)
    world, escaped = drive(trap, start, target, 400)
    assert escaped > 0
    assert math.dist(world.xy, target) < 0.3 and not world.collided
    # Without the escape term the same agent stays in the trap.
    stuck, _ = drive(trap, start, target, 400, dataclasses.replace(ControllerConfig(), w_esc=0.0))
    assert stuck.xy[0] < 3.0


def test_escape_term_timing_and_side():
    cfg = ControllerConfig()
    ctl = PotentialFieldController(cfg, 1.0, 0.3, BOUNDS)
    pos, target = np.array([0.0, 0.0]), np.array([5.0, 0.0])
    f_des, f_obs = np.array([2.0, 0.0]), np.array([-1.0, 0.4])  # the obstacle pushes back and a bit up
    outputs = [ctl.escape(pos, f_des, f_obs, target) for _ in range(cfg.stuck_window - 1 + cfg.escape_steps)]
    assert all(np.all(o == 0) for o in outputs[: cfg.stuck_window - 1])
    for o in outputs[cfg.stuck_window - 1 :]:  # tangential (perpendicular to F_des), 2 v_max, on F_obs's side
        np.testing.assert_allclose(o, [0.0, 2.0])
    assert not ctl.escaping
    # Moving again, it stays off.
    after = [ctl.escape(np.array([0.5 * i, 0.0]), f_des, f_obs, np.array([50.0, 0.0])) for i in range(1, 30)]
    assert all(np.all(o == 0) for o in after)
    ctl.reset()
    flipped = [ctl.escape(pos, f_des, np.array([-1.0, -0.4]), target) for _ in range(cfg.stuck_window)]
    np.testing.assert_allclose(flipped[-1], [0.0, -2.0])
    # Moving on, or already near the target, it never fires.
    ctl.reset()
    moving = [ctl.escape(np.array([0.1 * i, 0.0]), f_des, f_obs, target) for i in range(40)]
    assert all(np.all(o == 0) for o in moving)
    near = [ctl.escape(np.array([4.5, 0.0]), f_des, f_obs, target) for _ in range(40)]
    assert all(np.all(o == 0) for o in near) and not ctl.escaping


def test_obstacle_and_wall_repulsion_law():
    cfg = ControllerConfig()
    ctl = PotentialFieldController(cfg, 1.0, 0.3, BOUNDS)
    obstacles = Obstacles([rect(4.0, -1.0, 6.0, 1.0)])
    for gap in (0.2, 0.6, 1.2):
        f = ctl.obstacle_repulsion(np.array([4.0 - 0.3 - gap, 0.0]), obstacles)
        expected = min(cfg.obstacle_gain * (1 / gap - 1 / cfg.obstacle_influence) / gap**2, 8.0)
        np.testing.assert_allclose(f, [-expected, 0.0], rtol=1e-9)
    assert np.all(ctl.obstacle_repulsion(np.array([4.0 - 0.3 - 1.6, 0.0]), obstacles) == 0)
    # Walls push inward by the same law (distance to the wall line).
    f = ctl.obstacle_repulsion(np.array([-5.0 + 0.3 + 0.7, 5.0]), Obstacles([]))
    np.testing.assert_allclose(f, [cfg.obstacle_gain * (1 / 0.7 - 1 / cfg.obstacle_influence) / 0.49, 0.0])
    # Inside an obstacle (penetrated): pushed out, not further in.
    assert ctl.obstacle_repulsion(np.array([4.1, 0.0]), obstacles)[0] < 0


def test_enemy_repulsion_pushes_out_of_view():
    cfg = ControllerConfig()
    ctl = PotentialFieldController(cfg, 1.0, 0.3, BOUNDS)
    enemies = EnemyState(np.array([[0.0, 0.0], [9.0, 9.0]]), np.array([0.0, 1.0]), np.full(2, math.radians(60)), 5.0, 1.5)
    pos = np.array([2.0, 0.3])
    f = ctl.enemy_repulsion(pos, enemies, np.array([0]))
    lateral, away = np.array([0.0, 1.0]), pos / np.hypot(*pos)
    expected = (lateral + 0.5 * away) / np.hypot(*(lateral + 0.5 * away)) * cfg.enemy_gain
    np.testing.assert_allclose(f, expected)
    assert np.all(ctl.enemy_repulsion(pos, enemies, np.array([], dtype=int)) == 0)


def test_anticipation_from_predicted_fovs():
    cfg = ControllerConfig()
    ctl = PotentialFieldController(cfg, 1.0, 0.3, BOUNDS)
    # The enemy walks toward the agent at 0.3 m/s: out of range now, in view in 2 s and in 3 s.
    enemies = EnemyState(np.array([[0.0, 0.0]]), np.array([0.0]), np.array([math.radians(60)]), 5.0, 1.5)
    vel = np.array([[0.3, 0.0]])
    pos = np.array([5.5, 0.2])
    f = ctl.anticipation(pos, enemies, vel, Obstacles([]))
    expected = np.zeros(2)
    for k, weight in ((2, 0.75), (3, 0.5)):  # tau = 2 s and 3 s, weights 1 - (k - 1) / (n + 1)
        epos = np.array([0.3 * k, 0.0])
        rel = pos - epos
        d = np.array([0.0, 1.0]) + 0.5 * rel / np.hypot(*rel)
        expected += weight * d / np.hypot(*d)
    np.testing.assert_allclose(f, cfg.ant_gain * expected)
    # An obstacle between them hides the agent from every prediction.
    assert np.all(ctl.anticipation(pos, enemies, vel, Obstacles([rect(3.0, -0.5, 3.5, 0.9)])) == 0)
    assert np.all(ctl.anticipation(pos, NO_ENEMIES, np.zeros((0, 2)), Obstacles([])) == 0)


def test_force_is_the_weighted_sum_of_the_terms():
    cfg = ControllerConfig(w_des=0.7, w_obs=1.3, w_enemy=0.4, w_ant=2.0, w_esc=0.6)
    obstacles = Obstacles([rect(4.0, -1.0, 6.0, 1.0)])
    enemies = EnemyState(np.array([[1.0, 3.0]]), np.array([-1.2]), np.array([math.radians(60)]), 5.0, 1.5)
    vel = np.array([[0.1, -0.28]])
    pos, target = np.array([2.9, 0.4]), np.array([8.0, 0.0])
    terms = PotentialFieldController(cfg, 1.0, 0.3, BOUNDS)
    f_des = terms.attraction(pos, target)
    f_obs = terms.obstacle_repulsion(pos, obstacles)
    f_enemy = terms.enemy_repulsion(pos, enemies, np.array([0]))
    f_ant = terms.anticipation(pos, enemies, vel, obstacles)
    assert np.any(f_obs != 0) and np.any(f_enemy != 0) and np.any(f_ant != 0)
    force = PotentialFieldController(cfg, 1.0, 0.3, BOUNDS).force(pos, target, obstacles, enemies, vel, np.array([0]))
    expected = cfg.w_des * f_des + cfg.w_obs * f_obs + cfg.w_enemy * f_enemy + cfg.w_ant * f_ant
    np.testing.assert_allclose(force, expected)
