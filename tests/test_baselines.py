"""The classical baselines (VFH+, DWA, greedy, MPPI): their shared planning model against the real world, each
method's pure stages on hand-built scenes, and whole episodes on an empty map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from actors.policies import make_policy
from actors.policies._planning import Clearance, Dynamics, inverse_smoothing
from actors.policies.base import run_low_level
from actors.policies.dwa import (
    DWAPolicy,
    admissible,
    arc_rollouts,
    clearance_cost,
    dynamic_window,
    exposure_cost,
    heading_cost,
    speed_cost,
)
from actors.policies.greedy import GreedyPolicy, greedy_costs
from actors.policies.mppi import MPPITracker, mppi_update
from actors.policies.vfh import (
    VFHPlusPolicy,
    binary_histogram,
    boundary_samples,
    exposed_sectors,
    masked_histogram,
    primary_histogram,
    sector_distance,
    select_direction,
    valleys,
)
from actors.world import World
from common.config import WorldConfig
from common.geometry import EnemyState, Obstacles, predicted_seen, seen_by

EMPTY = WorldConfig(n_obstacles=(0, 0), n_enemies=(0, 0))
FAR = (-50.0, -50.0, 50.0, 50.0)  # bounds whose walls stay out of every hand-built scene
N = 72


def square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def enemy(x: float, y: float, heading: float, aperture_deg: float = 60.0) -> EnemyState:
    return EnemyState(np.array([[x, y]]), np.array([heading]), np.array([math.radians(aperture_deg)]), 5.0, 1.5)


def sector_angle(sector: float) -> float:
    return 2 * math.pi * sector / N


# -- the shared planning model ----------------------------------------------------------------------------
def test_rollout_predicts_the_world_exactly_on_an_empty_map():
    world = World(EMPTY, 0, 0)
    dyn = Dynamics.of(EMPTY)
    rng = np.random.default_rng(3)
    for _ in range(3):  # leave rest first, so the current velocity matters
        world.step(dyn.command(np.array([0.6, 0.2]), world.velocity))
    targets = rng.uniform(-1.0, 1.0, (1, 6, 2))
    positions, velocities = dyn.rollout(world.position, world.velocity, targets)
    fixed = world.position + EMPTY.dt * world.velocity
    after = []
    for k in range(6):
        world.step(dyn.command(targets[0, k], world.velocity))
        np.testing.assert_allclose(world.velocity, velocities[0, k], atol=1e-9)
        after.append(world.position)
    # The first step moves with the current velocity; command k first moves the agent in the step after it.
    np.testing.assert_allclose(after[0], fixed, atol=1e-9)
    np.testing.assert_allclose(np.array(after[1:]), positions[0, :5], atol=1e-9)


def test_inverse_smoothing_reaches_the_target_velocity_in_one_step():
    world = World(EMPTY, 0, 0)
    world.step(np.array([3.0, 0.0]))
    target = np.array([0.1, 0.5])
    world.step(inverse_smoothing(target, world.velocity, EMPTY.smoothing))
    np.testing.assert_allclose(world.velocity, target, atol=1e-9)


def test_bounded_command_stays_within_its_limit_and_moves_toward_the_target():
    dyn = Dynamics.of(EMPTY, command_limit=2.0)
    v = np.array([1.0, 0.0])
    u = dyn.command(np.array([-1.0, 0.0]), v)  # a full reversal is out of one step's reach
    assert math.hypot(*u) <= dyn.u_max + 1e-9
    assert dyn.step(v, u)[0] < v[0]
    with pytest.raises(ValueError):
        Dynamics.of(EMPTY, command_limit=0.0)


def test_braking_distance_matches_the_world():
    dyn = Dynamics.of(EMPTY)
    world = World(EMPTY, 0, 0)
    while world.velocity[0] < 0.999:
        world.step(dyn.command(np.array([1.0, 0.0]), world.velocity))
    predicted = float(dyn.braking_distance(np.array([world.velocity[0]]))[0])
    start = world.position[0]
    while world.velocity[0] > 1e-9:
        world.step(dyn.command(np.zeros(2), world.velocity))
    world.step(dyn.command(np.zeros(2), world.velocity))
    assert world.position[0] - start == pytest.approx(predicted, abs=1e-6)
    assert predicted > 0.3  # the smoothing really costs braking distance
    # The closed form against the step-by-step recursion at other speeds.
    for speed in (0.0, 0.05, 0.2, 0.55, 1.0):
        s, travelled = speed, 0.0
        while s > 0:
            travelled += dyn.dt * s
            s = max(0.0, dyn.beta * s - dyn.reach)
        assert dyn.braking_distance(np.array([speed]))[0] == pytest.approx(travelled, abs=1e-12)


def test_clearance_and_exposure_agree_with_the_geometry_module():
    world = World(WorldConfig(), 1000, 0)
    pts = np.random.default_rng(0).uniform(-4.9, 14.9, (1500, 2))
    clearance = Clearance(world.obstacles, world.cfg.bounds)
    reference = np.minimum(world.obstacles.signed_distance(pts), clearance.walls(pts))
    np.testing.assert_allclose(clearance(pts), reference, atol=1e-9)
    assert (clearance(pts) < 0).any()  # some points fall inside obstacles
    seen = predicted_seen(pts.reshape(30, 50, 2), np.zeros(50), world.enemies, world.enemy_velocity, world.obstacle_edges)
    expected = seen_by(pts, world.enemies, world.obstacle_edges).any(axis=1)
    np.testing.assert_array_equal(seen.ravel(), expected)
    assert expected.sum() > 20


def test_clearance_near_a_centre_ignores_only_obstacles_out_of_reach():
    world = World(WorldConfig(), 1001, 0)
    clearance = Clearance(world.obstacles, world.cfg.bounds)
    rng = np.random.default_rng(1)
    checked = 0
    for centre in rng.uniform(-4.0, 14.0, (40, 2)):
        pts = centre + rng.uniform(-0.5, 0.5, (30, 2))
        full, near = clearance(pts), clearance(pts, centre, 2.0)
        assert (near >= full).all(), "leaving obstacles out can only open space"
        # An obstacle surface within 1.5 m of a point 0.5 m from the centre is within the 2 m reach.
        close = full <= 1.5
        np.testing.assert_array_equal(near[close], full[close])
        checked += close.sum()
    assert checked > 200


def test_exposure_predicts_moving_enemies():
    e = enemy(0.0, 0.0, 0.0)
    point = np.array([[[0.0, 4.0], [0.0, 4.0]]])  # (1, 2, 2): the same point now and in 10 s
    moving_up = np.array([[0.0, 0.3]])
    seen = predicted_seen(point, np.array([0.0, 10.0]), e, moving_up, np.zeros((0, 2, 2)))
    np.testing.assert_array_equal(seen, [[False, True]])  # the enemy arrives within its ring


# -- whole episodes --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["vfh", "dwa", "greedy", "mppi"])
def test_each_baseline_reaches_the_goal_on_an_empty_map_within_the_speed_cap(name):
    world = World(EMPTY, 0, 0)
    policy = make_policy(name)
    policy.reset(world)
    speeds = []
    while not world.done:
        world.step(policy.command(world))
        speeds.append(math.hypot(*world.velocity))
    assert world.success
    assert world.t < EMPTY.max_steps
    assert not world.collided
    assert max(speeds) <= EMPTY.v_max + 1e-9
    # 25.5 m at 1 m/s plus the smoothing's spin-up: anything much slower means the method dawdles.
    assert world.t * EMPTY.dt < 40.0


def test_baselines_run_on_a_default_map_and_are_deterministic():
    for name in ("vfh", "dwa", "greedy", "mppi"):
        runs = []
        for _ in range(2):
            world = World(WorldConfig(max_steps=60), 1000, 0)
            run_low_level(world, make_policy(name))
            runs.append(np.array(world.trajectory))
        assert len(runs[0]) == 61, name
        np.testing.assert_array_equal(runs[0], runs[1], err_msg=name)


# -- VFH+ ---------------------------------------------------------------------------------------------------
def vfh_scene(polygons: list[np.ndarray]) -> np.ndarray:
    return boundary_samples(Obstacles(polygons), FAR, 0.1)


def test_vfh_free_space_heads_straight_to_the_target():
    samples = vfh_scene([])
    primary = primary_histogram(np.zeros(2), samples, N, 2.5, 0.5)
    assert not primary.any()
    blocked = binary_histogram(primary, None, 2.0, 4.0)
    assert select_direction(blocked, 10.0, 0.0, 0.0, 16) == pytest.approx(10.0)


def test_vfh_avoids_an_obstacle_dead_ahead():
    obstacle = square(2.0, 0.0, 0.5)
    samples = vfh_scene([obstacle])
    primary = primary_histogram(np.zeros(2), samples, N, 2.5, 0.5)
    blocked = binary_histogram(primary, None, 2.0, 4.0)
    assert blocked[0] and not blocked[N // 4]
    chosen = select_direction(blocked, 0.0, 0.0, 0.0, 16)
    assert chosen is not None and not blocked[round(chosen) % N]
    # The chosen ray clears the obstacle by more than the agent radius.
    angle = sector_angle(chosen)
    ray = np.linspace(0, 3.0, 61)[:, None] * np.array([math.cos(angle), math.sin(angle)])
    assert Clearance(Obstacles([obstacle]), FAR)(ray).min() > 0.3
    # ... and turns no farther than needed: the nearest safe candidate, not the way back.
    assert abs(math.degrees(math.remainder(angle, 2 * math.pi))) < 80


def test_vfh_binary_histogram_hysteresis():
    primary = np.array([5.0, 3.0, 1.0, 3.0])
    np.testing.assert_array_equal(binary_histogram(primary, None, 2.0, 4.0), [True, False, False, False])
    previous = np.array([False, True, True, False])
    np.testing.assert_array_equal(binary_histogram(primary, previous, 2.0, 4.0), [True, True, False, False])
    with pytest.raises(ValueError):
        binary_histogram(primary, None, 4.0, 2.0)


def test_vfh_masked_histogram_blocks_what_the_turning_circle_cannot_reach():
    cell = np.array([[0.5, 1.0]])  # left of the heading (+x), inside the left trajectory circle
    free = np.zeros(N, dtype=bool)
    masked = masked_histogram(free, np.zeros(2), 0.0, cell, 1.0, 0.5, 2.5)
    assert masked[N // 4] and masked[N // 3]  # 90 and 120 deg: beyond the cell on the left
    assert not masked[0] and not masked[N // 12] and not masked[-N // 4]  # ahead, 30 deg left, 90 deg right
    np.testing.assert_array_equal(masked_histogram(free, np.zeros(2), 0.0, cell, 0.0, 0.5, 2.5), free)


def test_vfh_valleys_wrap_around():
    blocked = np.zeros(12, dtype=bool)
    blocked[[3, 4, 8]] = True
    assert sorted(valleys(blocked)) == [(5, 7), (9, 2)]
    assert valleys(np.zeros(6, dtype=bool)) == [(0, 5)]
    assert valleys(np.ones(6, dtype=bool)) == []


def test_vfh_enemy_fov_over_the_direct_path_shifts_the_choice():
    e = enemy(1.5, -4.5, math.pi / 2)  # looks up across the direct path toward +x
    exposed = exposed_sectors(np.zeros(2), N, 1.0, e, np.zeros((0, 2, 2)))
    assert exposed[0] and not exposed.all()
    free = np.zeros(N, dtype=bool)
    assert select_direction(free, 0.0, 0.0, 0.0, 16, exposed=exposed, mu_exposure=0.0) == pytest.approx(0.0)
    chosen = select_direction(free, 0.0, 0.0, 0.0, 16, exposed=exposed, mu_exposure=60.0)
    assert chosen != pytest.approx(0.0) and not exposed[round(chosen) % N]
    # The unexposed heading nearest the target (30 deg here), not an arbitrary one.
    unexposed = np.flatnonzero(~exposed)
    assert chosen == unexposed[np.argmin(sector_distance(unexposed, 0.0, N))]


@pytest.mark.parametrize(
    "make",
    [
        lambda: VFHPlusPolicy(n_sectors=72, s_max=80),
        lambda: VFHPlusPolicy(low_threshold=5.0, high_threshold=2.0),
        lambda: VFHPlusPolicy(window=0.0),
        lambda: DWAPolicy(horizon=0.0),
        lambda: DWAPolicy(n_speeds=1),
        lambda: GreedyPolicy(n_headings=2),
        lambda: MPPITracker(horizon_steps=0),
        lambda: MPPITracker(temperature=0.0),
    ],
)
def test_bad_parameters_are_refused_at_construction(make):
    with pytest.raises(ValueError):
        make()


def test_vfh_boundary_samples_refuse_a_zero_spacing():
    with pytest.raises(ValueError):
        boundary_samples(Obstacles([]), FAR, 0.0)


# -- DWA ---------------------------------------------------------------------------------------------------
def test_dwa_window_holds_only_reachable_first_velocities():
    dyn = Dynamics.of(EMPTY)
    vel = np.array([0.8, 0.0])
    speeds, turns = dynamic_window(vel, 0.0, dyn, 7, 15, 2.0)
    first = speeds[:, None] * np.stack([np.cos(turns * dyn.dt), np.sin(turns * dyn.dt)], axis=1)
    assert len(speeds) > 10
    assert np.all(np.hypot(*(first - dyn.beta * vel).T) <= dyn.reach + 1e-9)
    assert speeds.min() > 0.0  # a full stop is out of one step's reach at 0.8 m/s


def test_dwa_admissible_velocities_exclude_hitting_a_wall_at_distance_d():
    dyn = Dynamics.of(EMPTY)
    d = 0.4  # gap from the agent's surface to the wall ahead
    wall = np.array([[0.3 + d, -3.0], [1.3 + d, -3.0], [1.3 + d, 3.0], [0.3 + d, 3.0]])
    clearance = Clearance(Obstacles([wall]), FAR)
    vel = np.array([0.6, 0.0])
    speeds = np.array([0.7, 0.35, 0.0])
    positions, _ = arc_rollouts(np.zeros(2), vel, 0.0, speeds, np.zeros(3), dyn.dt, 8)
    gap = clearance(positions) - 0.3
    assert (gap[0] < 0).any() and (gap[1] < 0).any()  # both straight arcs reach the wall within the horizon
    np.testing.assert_array_equal(admissible(gap, speeds, dyn), [False, True, True])
    # Already inside the safety margin: arcs that do not go deeper stay admissible, so the agent can leave.
    inside = np.full((2, 8), -0.02)
    inside[0, 1:] = -0.04  # the first arc digs in at once
    np.testing.assert_array_equal(admissible(inside, np.array([0.5, 0.5]), dyn, current=-0.02), [False, True])
    # Away from the wall everything is admissible.
    far_gap = clearance(positions - np.array([5.0, 0.0])) - 0.3
    assert admissible(far_gap, speeds, dyn).all()


def test_dwa_cost_terms_rank_hand_made_options():
    goal = np.array([10.0, 0.0])
    ends = np.array([[1.0, 0.0], [1.0, 0.0]])
    toward, away = heading_cost(ends, np.array([0.0, math.pi / 2]), goal)
    assert toward < away and toward == pytest.approx(0.0) and away == pytest.approx(0.5)
    open_, tight = clearance_cost(np.array([0.9, 0.1]), 1.0)
    assert open_ < tight
    fast, slow = speed_cost(np.array([1.0, 0.2]), 1.0)
    assert fast < slow
    # Exposure on real rollouts: an arc through an enemy's sector against one behind it.
    e = enemy(0.0, 3.0, -math.pi / 2)  # looking down at the x axis
    arcs, _ = arc_rollouts(np.zeros(2), np.zeros(2), 0.0, np.array([1.0, 1.0]), np.zeros(2), 0.25, 8)
    arcs[1] += np.array([0.0, 6.0])  # the same arc, behind the enemy
    hidden, seen = exposure_cost(predicted_seen(arcs, np.full(8, 0.0), e, np.zeros((1, 2)), np.zeros((0, 2, 2))))[::-1]
    assert hidden < seen and seen > 0.5


def watched_line() -> tuple[World, np.ndarray, np.ndarray, EnemyState]:
    """An empty map, the agent cruising at v_max toward the goal, and one narrow-eyed enemy 3.5 m ahead on its
    line, looking back down it: (world for reset, position, velocity, enemy)."""
    world = World(EMPTY, 0, 0)
    dyn = Dynamics.of(EMPTY)
    diagonal = np.array([1.0, 1.0]) / math.sqrt(2)
    for _ in range(12):
        world.step(dyn.command(diagonal, world.velocity))
    watcher = enemy(*(world.position + 3.5 * diagonal), -3 * math.pi / 4, aperture_deg=20.0)
    return world, world.position, world.velocity, watcher


@pytest.mark.parametrize("method", ["dwa", "mppi"])
def test_the_exposure_term_bends_the_plan_out_of_a_watched_line(method):
    turn = {}
    for weight in (0.0, 5.0):
        world, pos, vel, watcher = watched_line()
        planner = DWAPolicy(w_exposure=weight) if method == "dwa" else MPPITracker(w_exposure=weight)
        planner.reset(world)
        dyn = planner.dynamics
        v = vel
        for _ in range(3):  # three planning steps on the model, as the world would execute them
            target = planner.plan(pos, v, world.goal, watcher, np.zeros((1, 2)), world.obstacle_edges)
            pos, v = pos + dyn.dt * v, dyn.reachable(target, v)
        turn[weight] = abs(math.degrees(math.atan2(v[1], v[0]) - math.atan2(vel[1], vel[0])))
    assert turn[0.0] < 3.0  # straight on when exposure is free
    assert turn[5.0] > 8.0


# -- greedy ------------------------------------------------------------------------------------------------
def test_greedy_costs_prefer_progress_then_clearance_and_cover():
    goal = np.array([5.0, 0.0])
    points = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    gap = np.array([1.0, 1.0, 0.1, 1.0, -0.1])
    seen = np.array([False, False, False, True, False])
    cost = greedy_costs(points, goal, gap, seen, 0.5, 1.0, 2.0)
    assert cost[0] < cost[1]  # progress
    assert cost[0] < cost[2]  # clearance
    assert cost[0] < cost[3]  # exposure
    assert cost[4] == math.inf  # contact


# -- MPPI --------------------------------------------------------------------------------------------------
def test_mppi_update_lowers_a_quadratic_cost_from_its_initial_mean():
    target = np.array([[0.5, -0.3], [0.2, 0.8], [-0.6, 0.1]])

    def cost(samples: np.ndarray) -> np.ndarray:
        return ((samples - target) ** 2).sum(axis=(1, 2))

    rng = np.random.default_rng(0)
    mean = np.zeros_like(target)
    initial = float(cost(mean[None])[0])
    history = []
    for _ in range(30):
        mean, _ = mppi_update(mean, cost, rng, 64, 0.3, 0.05)
        history.append(float(cost(mean[None])[0]))
    assert history[-1] < 0.05 * initial
    assert history[4] < initial


def test_mppi_tracker_heads_for_its_target_and_resets_on_a_new_world():
    tracker = MPPITracker()
    world = World(EMPTY, 0, 0)
    target = world.position + np.array([0.0, 5.0])  # straight up, not the goal's diagonal
    for _ in range(8):
        world.step(tracker(world, target))
    assert world.velocity[1] > 0.3 and abs(world.velocity[0]) < 0.15
    # Handed a new world, it starts over: the same first command as a brand-new tracker there.
    fresh, twin = World(EMPTY, 0, 0), World(EMPTY, 0, 0)
    np.testing.assert_array_equal(tracker.command(fresh, fresh.goal), MPPITracker().command(twin, twin.goal))
    assert tracker.world is fresh
