"""The default pipeline of SPEC section 7 on hand-built scenes and real worlds: cover candidates and their
masks, the exposure features, the hiding tracker, world clones, the oracle, the hysteresis that follows a
candidate's identity, and the pipeline a checkpoint records."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely

from actors.env import HavenNavEnv
from actors.policies.oracle import OraclePolicy
from actors.policies.route import RoutePolicy
from actors.tracker import HidingTracker
from actors.world import World
from common.candidates import (
    GOAL_ID, OBSTACLE_ID, RING_ID, WAIT_ID, Candidates, cover_candidates, make_candidates, obstacle_candidates, subgoal_reached,
    tracking_target,
)  # fmt: skip
from common.config import ConfigError, EnvConfig, TrackerConfig, WorldConfig, method_env, paper_env
from common.features import (
    EXPOSURE_FEATURE_NAMES, FEATURE_TIMES, LOOKAHEAD_FEATURE_NAMES, candidate_features, exposure_features, feature_hypotheses,
    via_features, via_hypotheses,
)  # fmt: skip
from common.geometry import EnemyState, Obstacles
from common.pipeline import env_from_record, pipeline_record

CFG = dataclasses.replace(EnvConfig().candidates, generator="cover", max_candidates=15)
BOUNDS = (-5.0, -5.0, 15.0, 15.0)
RADIUS = 0.3


def square(cx: float, cy: float, half: float) -> np.ndarray:
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def enemy(x: float, y: float, heading: float, vx: float = 0.0, vy: float = 0.0) -> tuple[EnemyState, np.ndarray]:
    return EnemyState(np.array([[x, y]]), np.array([heading]), np.array([math.radians(60)]), 5.0, 1.5), np.array([[vx, vy]])


def cover(agent, goal, polys, enemies, velocity, cfg=CFG) -> Candidates:
    return cover_candidates(np.array(agent, float), np.array(goal, float), Obstacles(polys), enemies, velocity, BOUNDS, cfg, RADIUS)


# -- cover candidates ---------------------------------------------------------------------------------------


def test_cover_point_is_on_the_side_hidden_from_the_enemy():
    # An enemy west of a box, looking east at it: the box's cover point is on its east side, in its shadow.
    box = square(5.0, 5.0, 1.0)
    e, v = enemy(1.0, 5.0, 0.0)
    c = cover((5.0, 1.0), (14.0, 14.0), [box], e, v)
    assert c.ids[0] == GOAL_ID and c.mask[0]
    slot = int(np.flatnonzero(c.ids == OBSTACLE_ID + 0)[0])
    assert c.mask[slot] and c.obstacle[slot] == 0
    x, y = c.points[slot]
    assert x > 6.0, "the offered point is behind the box, seen from the enemy"
    assert Obstacles([box]).distance((x, y)) >= RADIUS + CFG.cover_margin - 1e-6
    np.testing.assert_array_equal(c.points, c.approach)


def test_ring_points_are_masked_in_view_inside_obstacles_and_outside_the_walls():
    # The agent in a corner: ring points beyond the walls are masked; so is a ring point an enemy sees now
    # and one inside an obstacle.
    agent = (-4.0, 5.0)
    box = square(-4.0, 7.5, 0.8)  # covers the ring's north point (-4, 7.5)
    e, v = enemy(-4.0, 0.5, math.pi / 2)  # looks north along the agent's column from below: sees (-4, 2.5)
    c = cover(agent, (14.0, 14.0), [box], e, v)
    ring = {int(i) - RING_ID: s for s, i in enumerate(c.ids) if i >= RING_ID}
    assert len(ring) == CFG.ring_points == 8
    angles = 2 * np.pi * np.arange(8) / 8
    for j, slot in ring.items():
        np.testing.assert_allclose(c.points[slot], np.array(agent) + CFG.ring_radius * np.array([math.cos(angles[j]), math.sin(angles[j])]))
    assert not c.mask[ring[4]], "west of the agent is outside the walls"
    assert not c.mask[ring[2]], "north is inside the obstacle"
    assert not c.mask[ring[6]], "south is in the enemy's view"
    assert c.mask[ring[0]], "east is free and hidden"


def test_cover_candidates_fill_c_slots_and_refuse_a_ring_without_room():
    polys = [square(float(x), 4.0, 0.6) for x in range(-3, 9, 2)]
    e, v = enemy(10.0, 0.0, math.pi)
    c = cover((0.0, 0.0), (14.0, 14.0), polys, e, v)
    assert c.count == CFG.max_candidates == 15
    n_obstacle = int(((c.ids >= OBSTACLE_ID) & (c.ids < RING_ID)).sum())
    assert n_obstacle == min(len(polys), CFG.max_candidates - 1 - CFG.ring_points)
    assert len(set(c.ids[c.ids >= 0].tolist())) == int((c.ids >= 0).sum()), "identities are unique"
    with pytest.raises(ValueError, match="room"):
        cover((0.0, 0.0), (14.0, 14.0), polys, e, v, dataclasses.replace(CFG, max_candidates=5))


def test_decisions_of_the_cover_generator_never_end_on_reach_but_the_papers_do():
    e, v = enemy(10.0, 0.0, math.pi)
    c = cover((0.0, 0.0), (14.0, 14.0), [square(3.0, 3.0, 1.0)], e, v)
    for slot in range(c.count):
        assert not subgoal_reached(CFG, c, slot, tuple(c.approach[slot]))
    paper = paper_env(EnvConfig()).candidates
    assert subgoal_reached(paper, c, 1, tuple(c.approach[1])) and not subgoal_reached(paper, c, 0, (14.0, 14.0))


def test_the_wait_candidate_is_the_agents_own_position_masked_in_view_and_lasts_h_steps():
    paper = dataclasses.replace(EnvConfig().candidates, wait=True)
    polys = [square(float(x), 4.0, 0.6) for x in range(-3, 13, 2)]  # 8 obstacles for 7 slots
    agent, goal = np.array([0.0, 0.0]), np.array([14.0, 14.0])

    def offer(visible, cfg=paper):
        centres = np.array([p.mean(axis=0) for p in polys])
        return obstacle_candidates(agent, goal, Obstacles(polys), centres, visible, cfg, RADIUS)

    hidden = offer([shapely.Polygon(square(10.0, 10.0, 1.0))])
    assert hidden.ids[1] == WAIT_ID and hidden.mask[1]
    np.testing.assert_array_equal(hidden.points[1], agent)
    np.testing.assert_array_equal(hidden.approach[1], agent)
    assert not subgoal_reached(paper, hidden, 1, tuple(agent)), "waiting is never 'reached': it lasts H steps"
    assert hidden.count == 9 and int(((hidden.ids >= OBSTACLE_ID) & (hidden.ids < WAIT_ID)).sum()) == 7
    seen = offer([shapely.Polygon(square(0.0, 0.0, 1.0))])
    assert not seen.mask[1], "no waiting where an enemy sees the agent now"
    assert WAIT_ID not in offer([], EnvConfig().candidates).ids and paper_env(EnvConfig()).candidates.wait is False
    with pytest.raises(ValueError, match="wait"):
        offer([], dataclasses.replace(paper, max_candidates=1))
    e, v = enemy(10.0, 0.0, math.pi)
    with pytest.raises(ValueError, match="paper generator"):
        make_candidates(dataclasses.replace(CFG, wait=True), agent, goal, Obstacles(polys), np.zeros((8, 2)), None, RADIUS, e, v, BOUNDS)


def test_slot_of_follows_identity_through_a_re_sort():
    c = Candidates(np.zeros((3, 2)), np.zeros((3, 2)), np.array([True, True, False]), np.array([-1, 2, 5]), np.array([0, 3, 6]))
    assert c.slot_of(3) == 1 and c.slot_of(0) == 0
    assert c.slot_of(6) is None, "offered but masked"
    assert c.slot_of(99) is None and c.slot_of(None) is None


# -- exposure features --------------------------------------------------------------------------------------


def test_exposure_features_see_a_path_through_a_cone_and_a_hidden_cover():
    # The enemy at (0, 5) looks east; the agent at (3, 0). Going to A (1.5, 8) crosses the cone; B (6, 0)
    # stays south of it. C (4.5, 5) lies in the sector but in the shadow of a box at (3, 5).
    e, v = enemy(0.0, 5.0, 0.0)
    box = square(3.0, 5.0, 0.7)
    pts = np.array([[14.0, 14.0], [1.5, 8.0], [6.0, 0.0], [4.5, 5.0]])
    c = Candidates(pts, pts.copy(), np.ones(4, bool), np.full(4, -1), np.arange(4))
    f = exposure_features(np.array([3.0, 0.0]), np.array([14.0, 14.0]), c, e, v, Obstacles([box]), 1.0)
    path_seen, stay_seen, margin, facing, d_goal = f.T
    assert path_seen[1] > 0.2 and path_seen[2] == 0.0
    assert stay_seen[2] == 0.0 and stay_seen[3] == 0.0, "C is in the box's shadow"
    assert margin[1] > 0 and margin[2] > 0 and margin[3] < 0, "C is inside the sector (the margin ignores occlusion)"
    assert facing[3] == pytest.approx(1.0) and facing[2] < facing[3]
    np.testing.assert_allclose(d_goal, np.hypot(*(np.array([14.0, 14.0]) - pts).T))


def test_exposure_features_with_heading_hypotheses_give_the_chance_a_drifting_cone_sees_a_cover():
    # A still enemy at the origin looks east (60 deg cone); B, 50 deg off its heading, is outside the cone
    # today and for the constant-velocity prediction, inside it for the +1 sigma track once the drift passes
    # 20 deg (0.1 sqrt(n) rad does at n = 13 steps, 3.25 s): a chance of one in three at those times.
    still, v = enemy(0.0, 0.0, 0.0)
    b = [3.0 * math.cos(math.radians(50)), 3.0 * math.sin(math.radians(50))]
    pts = np.array([[14.0, 14.0], b])
    c = Candidates(pts, pts.copy(), np.ones(2, bool), np.full(2, -1), np.arange(2))
    agent, goal = np.array(b), np.array([14.0, 14.0])
    cv = exposure_features(agent, goal, c, still, v, Obstacles([]), 1.0)
    drift = exposure_features(agent, goal, c, still, v, Obstacles([]), 1.0, feature_hypotheses((-1.0, 0.0, 1.0), 0.1, 0.25))
    assert cv[1, 1] == 0.0, "constant velocity never sees B"
    steps = np.round(np.asarray(FEATURE_TIMES) / 0.25)
    expected = np.where(30 + np.degrees(0.1 * np.sqrt(steps)) >= 50, 1 / 3, 0.0).mean()
    assert expected > 0 and drift[1, 1] == pytest.approx(expected)
    np.testing.assert_array_equal(drift[:, 2:], cv[:, 2:])  # only the predictions change
    zero = exposure_features(agent, goal, c, still, v, Obstacles([]), 1.0, feature_hypotheses((0.0,), 0.1, 0.25))
    np.testing.assert_array_equal(zero, cv)  # one track at zero spread: the constant-velocity prediction
    assert feature_hypotheses((), 0.1, 0.25) is None


def test_exposure_schema_extends_the_papers_sixteen():
    e, v = enemy(0.0, 5.0, 0.0)
    c = cover((3.0, 0.0), (14.0, 14.0), [square(6.0, 5.0, 0.7)], e, v)
    args = (np.array([3.0, 0.0]), np.zeros(2), np.array([14.0, 14.0]), c, e, Obstacles([square(6.0, 5.0, 0.7)]), False)
    paper = candidate_features(*args)
    full = candidate_features(*args, "exposure", v, 1.0)
    assert full.shape == (c.count, len(EXPOSURE_FEATURE_NAMES)) == (15, 21)
    np.testing.assert_array_equal(full[:, :16], paper)
    assert np.all(full[~c.mask & (c.ids < 0)] == 0), "padding stays zero"
    with pytest.raises(ValueError, match="enemy_velocity"):
        candidate_features(*args, "exposure")
    with pytest.raises(ValueError, match="unknown feature schema"):
        candidate_features(*args, "nope", v)


def route_scene():
    """An agent at the origin, the goal 10 m east and a second candidate B at (0, 6); a still enemy at (5, -4)
    looks north (60 deg, 5 m). No drift (turn_std 0): all three heading hypotheses are the constant-velocity
    track."""
    e, v = enemy(5.0, -4.0, math.pi / 2)
    agent, goal = np.zeros(2), np.array([10.0, 0.0])
    pts = np.array([goal, [0.0, 6.0]])
    c = Candidates(pts, pts.copy(), np.ones(2, bool), np.full(2, -1), np.arange(2))
    return agent, goal, c, e, v, via_hypotheses(0.0, 0.25)


def test_via_features_price_the_route_through_each_candidate_to_the_goal():
    # The straight line is in the enemy's sector for |x - 5| <= 4 tan 30 deg, times 3.0 .. 7.0 s at 1 m/s,
    # 9 samples of 0.5 s. Via B (0, 6) the route heads north for one period (2 s) and passes the sector's far edge.
    agent, goal, c, e, v, via = route_scene()
    seen, time_ = via_features(agent, goal, c, e, v, Obstacles([]), 1.0, 2.0, via).T
    assert seen[0] == pytest.approx(4.5) and 0 < seen[1] < seen[0]
    np.testing.assert_allclose(time_, [10.0, 2.0 + math.hypot(10.0, 2.0)])
    wall = np.array([[3.0, -2.0], [7.0, -2.0], [7.0, -1.5], [3.0, -1.5]])  # between the enemy and both routes
    hidden = via_features(agent, goal, c, e, v, Obstacles([wall]), 1.0, 2.0, via)
    np.testing.assert_array_equal(hidden[:, 0], 0.0)
    np.testing.assert_array_equal(hidden[:, 1], time_)
    # Only the times before arrival count: a goal at x = 3 is reached at 3 s, the one seen sample.
    near = np.array([3.0, 0.0])
    one = Candidates(near[None], near[None], np.ones(1, bool), np.full(1, -1), np.arange(1))
    assert via_features(agent, near, one, e, v, Obstacles([]), 1.0, 2.0, via)[0, 0] == pytest.approx(0.5)
    nobody = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), 5.0, 1.5)
    np.testing.assert_array_equal(via_features(agent, goal, c, nobody, np.zeros((0, 2)), Obstacles([]), 1.0, 2.0, via)[:, 0], 0.0)


def test_routes_go_around_an_obstacle_in_the_way_with_their_clearance():
    block = square(5.0, 0.0, 1.0)
    obstacles = Obstacles([block, square(5.0, 6.0, 1.0)])
    goal = np.array([10.0, 0.0])
    around, clear, inside = obstacles.routes_to(np.array([[0.0, 0.0], [0.0, 3.0], [5.0, 0.5]]), goal, 0.5)
    # Past a corner pushed out 0.5 m from both its edges (0.5 sqrt 2 along the diagonal), on either side.
    np.testing.assert_allclose(np.abs(around[1:-1]), np.abs([[3.5, 1.5], [6.5, 1.5]]), atol=1e-9)
    assert np.hypot(*np.diff(around, axis=0).T).sum() == pytest.approx(2 * math.hypot(3.5, 1.5) + 3.0)
    assert not obstacles.blocked(*around[0], *around[1]) and not obstacles.blocked(*around[1], *around[2])
    np.testing.assert_array_equal(clear, [[0.0, 3.0], goal])  # nothing in the way: straight
    np.testing.assert_array_equal(inside, [[5.0, 0.5], goal])  # leaves the obstacle it starts in straight
    assert all(np.array_equal(r, [s, goal]) for r, s in zip(Obstacles([]).routes_to(np.zeros((2, 2)), goal, 0.5), np.zeros((2, 2))))


def test_detour_schema_prices_the_route_around_the_obstacles_and_is_the_lookahead_one_without_them():
    agent, goal, c, e, v, via = route_scene()
    args = (agent, goal, c, e, v)
    free = Obstacles([])
    np.testing.assert_array_equal(
        via_features(*args, free, 1.0, 2.0, via, detour=True), via_features(*args, free, 1.0, 2.0, via)
    )
    # A block across the straight line to the goal, a little north of it: straight through it the route is
    # 10 s, and hidden while inside; around it, the goal's route turns at (2, 0) after one period, passes the
    # south-west corner pushed out to (3.5, -1.2) and runs along the face the enemy looks at, in its sector.
    block = Obstacles([square(5.0, 0.3, 1.0)])
    straight = via_features(*args, block, 1.0, 2.0, via)
    around = via_features(*args, block, 1.0, 2.0, via, detour=True)
    assert straight[0, 1] == pytest.approx(10.0)
    assert around[0, 1] == pytest.approx(2.0 + math.hypot(1.5, 1.2) + math.hypot(6.5, 1.2))
    assert around[0, 0] > straight[0, 0] + 1.0
    assert np.all(around[:, 1] >= straight[:, 1] - 1e-9)
    with pytest.raises(ValueError, match="needs the obstacles as an Obstacles"):
        candidate_features(agent, np.zeros(2), goal, c, e, block.edges, False, "detour", v, 1.0, None, 2.0, via)


def test_route_reads_the_schema_it_is_given():
    assert RoutePolicy(features="detour").env_config(EnvConfig()).candidates.features == "detour"
    assert RoutePolicy().env_config(EnvConfig()).candidates.features == "lookahead"
    with pytest.raises(ValueError, match="route reads a schema"):
        RoutePolicy(features="exposure")


def test_lookahead_schema_extends_the_exposure_schema():
    e, v = enemy(0.0, 5.0, 0.0)
    c = cover((3.0, 0.0), (14.0, 14.0), [square(6.0, 5.0, 0.7)], e, v)
    args = (np.array([3.0, 0.0]), np.zeros(2), np.array([14.0, 14.0]), c, e, Obstacles([square(6.0, 5.0, 0.7)]), False)
    exposure = candidate_features(*args, "exposure", v, 1.0)
    full = candidate_features(*args, "lookahead", v, 1.0, None, 2.0, via_hypotheses(0.1, 0.25))
    assert full.shape == (c.count, len(LOOKAHEAD_FEATURE_NAMES)) == (15, 23)
    np.testing.assert_array_equal(full[:, :21], exposure)
    assert np.all(full[~c.mask & (c.ids < 0)] == 0), "padding stays zero"
    with pytest.raises(ValueError, match="leg_seconds and via"):
        candidate_features(*args, "lookahead", v, 1.0)


def test_env_with_the_lookahead_schema_prices_the_goal_by_its_straight_line():
    cfg = EnvConfig()
    cfg.candidates = dataclasses.replace(cfg.candidates, features="lookahead")
    env = HavenNavEnv(cfg)
    obs, _ = env.reset(options={"map_seed": 3, "episode_seed": 0})
    assert obs["obs"].shape == (9, 3, 23) and env.observation_space.contains(obs)
    goal_row = obs["obs"][0, -1]
    assert goal_row[22] == pytest.approx(goal_row[6] / cfg.world.v_max, rel=1e-5)
    obs, *_ = env.step(0)
    assert env.observation_space.contains(obs)


# -- the hiding tracker -------------------------------------------------------------------------------------


def _world(**kw) -> World:
    return World(dataclasses.replace(WorldConfig(), **kw), 0, 0)


def test_hiding_tracker_reaches_the_goal_around_an_obstacle_in_the_way():
    # One wide obstacle right on the diagonal, no enemies: a local planner alone stalls against its face.
    world = World(WorldConfig(n_enemies=(0, 0)), 0, 0)
    world = World(world.cfg, 0, 0, world_map=type(world.map)((square(5.0, 5.0, 2.0),), world.cfg.bounds))
    tracker = HidingTracker()
    while not world.done:
        world.step(tracker(world, world.goal))
    assert world.success and not world.collided and world.t < 400


def test_hiding_tracker_waits_for_a_cone_to_pass_instead_of_walking_into_it():
    # An enemy walks east along y = 6 looking south at the agent's straight path to a target at (0, 8):
    # the PF-free straight line would cross its cone; the tracker hides until it is past.
    cfg = WorldConfig(n_obstacles=(0, 0), n_enemies=(0, 0))
    tracker = HidingTracker()
    tracker.bind(cfg, Obstacles([]))
    pos, vel, target = np.array([0.0, 0.0]), np.zeros(2), np.array([0.0, 8.0])
    ahead, v = enemy(-2.0, 6.0, -math.pi / 2, 0.3, 0.0)
    chosen = tracker.plan(pos, vel, target, ahead, v)
    free = tracker.plan(pos, vel, target, EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), 5.0, 1.5), np.zeros((0, 2)))
    assert free[1] > 0.9, "with nobody around it heads straight for the target"
    assert chosen[1] < 0.5, "with the cone ahead it does not walk on into it"


def test_waiting_where_it_stands_the_tracker_stays_unless_a_cone_comes():
    # The wait candidate's target is wherever the agent stands. With nobody around it stays; an enemy walking
    # east at y = 2.5, looking south, will sweep over it: it leaves the cone's way. A subgoal a micron away is
    # a subgoal like any other, whose progress counts over the distance left: pinned to it, the agent stands.
    cfg = WorldConfig(n_obstacles=(0, 0), n_enemies=(0, 0))
    nobody = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), 5.0, 1.5), np.zeros((0, 2))
    here = np.array([0.0, 0.0])
    coming = enemy(-1.8, 2.5, -math.pi / 2, 0.3, 0.0)
    tracker = HidingTracker()
    tracker.bind(cfg, Obstacles([]))
    np.testing.assert_array_equal(tracker.plan(here, np.zeros(2), here, *nobody), np.zeros(2))
    assert np.hypot(*tracker.plan(here, np.zeros(2), here, *coming)) > 0.5, "it leaves the cone's way"
    assert np.hypot(*tracker.plan(here, np.zeros(2), here + [1e-6, 0.0], *coming)) < 1e-3
    np.testing.assert_array_equal(tracking_target(WAIT_ID, np.array([5.0, 5.0]), here), here)
    np.testing.assert_array_equal(tracking_target(OBSTACLE_ID, np.array([5.0, 5.0]), here), [5.0, 5.0])


def test_hiding_tracker_holds_its_plan_for_replan_steps_and_replans_for_a_new_target():
    world = _world()
    tracker = HidingTracker(TrackerConfig(replan_steps=3))
    tracker(world, world.goal)
    first = tracker._held
    world.step(np.zeros(2))
    tracker(world, world.goal)
    assert tracker._held is first
    tracker(world, np.array([0.0, 10.0]))
    assert tracker._held is not first and tracker._held[1:3] == (0.0, 10.0)


def test_one_heading_hypothesis_at_zero_spread_is_the_constant_velocity_prediction():
    world = _world()
    rng = np.random.default_rng(3)
    plain, zero = HidingTracker(TrackerConfig(heading_spread=())), HidingTracker(TrackerConfig(heading_spread=(0.0,)))
    for tracker in (plain, zero):
        tracker.bind(world.cfg, world.obstacles)
    points = rng.uniform(0.0, 20.0, size=(40, len(plain.exposure_index), 2))
    np.testing.assert_allclose(
        zero.seen_chance(points, world.enemies, world.enemy_velocity),
        plain.seen_chance(points, world.enemies, world.enemy_velocity),
    )


def test_heading_hypotheses_give_the_chance_that_a_drifting_cone_sees_a_point():
    # A still enemy at the origin looking east with a 60 deg cone; a point 50 deg off its heading is outside
    # the cone today, inside it for the hypothesis that drifts +1 sigma (0.1 sqrt(n) rad after n steps: more
    # than the 20 deg needed at the horizon's last times), never for the others: one in three.
    cfg = WorldConfig(n_obstacles=(0, 0), n_enemies=(0, 0))
    tracker = HidingTracker(TrackerConfig(heading_spread=(-1.0, 0.0, 1.0)))
    tracker.bind(cfg, Obstacles([]))
    still, v = enemy(0.0, 0.0, 0.0)
    T = len(tracker.exposure_index)
    off = np.tile([[3.0 * math.cos(math.radians(50)), 3.0 * math.sin(math.radians(50))]], (T, 1))[None]
    ahead = np.tile([[3.0, 0.0]], (T, 1))[None]
    chance = tracker.seen_chance(np.concatenate([off, ahead]), still, v)
    drift = np.degrees(0.1 * np.sqrt(tracker.exposure_index + 2))
    np.testing.assert_allclose(chance[0], np.where(30 + drift >= 50, 1 / 3, 0.0))
    assert chance[0, -1] == pytest.approx(1 / 3) and (chance[1] == 1.0).all()
    constant = HidingTracker(TrackerConfig(heading_spread=()))
    constant.bind(cfg, Obstacles([]))
    assert constant.seen_chance(off, still, v).max() == 0.0, "constant velocity never sees it"


# -- clones and the oracle ----------------------------------------------------------------------------------


def test_a_clone_stepped_alike_stays_bit_identical_contacts_included():
    world = World(WorldConfig(), 5, 2)
    rng = np.random.default_rng(0)
    for _ in range(40):
        world.step(rng.normal(size=2) * 2)
    twin = world.clone()
    for u in rng.normal(size=(300, 2)) * 2:
        if world.done:
            break
        world.step(u)
        twin.step(u)
    np.testing.assert_array_equal(np.array(world.trajectory), np.array(twin.trajectory))
    assert world.metrics() == twin.metrics() and world.collision_steps > 0, "the scene has contacts"
    fresh = world.clone(np.random.default_rng(123)) if not world.done else None
    if fresh is not None:
        fresh.step(np.zeros(2))
        assert fresh.t == world.t + 1


def test_fair_clones_draw_other_noise_than_the_world():
    world = World(WorldConfig(), 5, 2)
    a, b = world.clone(), world.clone(np.random.default_rng(7))
    for _ in range(20):
        world.step(np.zeros(2))
        a.step(np.zeros(2))
        b.step(np.zeros(2))
    np.testing.assert_array_equal(world.enemy_pos, a.enemy_pos)
    assert not np.array_equal(world.enemy_pos, b.enemy_pos)


def test_oracle_costs_are_the_lookahead_it_claims():
    env = HavenNavEnv()
    obs, info = env.reset(options={"map_seed": 3, "episode_seed": 1})
    oracle = OraclePolicy(lookahead=6)
    oracle.attach(env)
    costs = oracle.costs(obs)
    assert set(costs) == set(np.flatnonzero(obs["obs_mask"]).tolist())
    assert all(c >= 0 for c in costs.values())
    assert oracle.select(obs, info) in costs
    assert env.world.t == 0, "the oracle never moves the real world"
    with pytest.raises(RuntimeError, match="attach"):
        OraclePolicy().costs(obs)


def test_an_oracle_that_knows_the_future_predicts_each_decision_exactly():
    # fair=False: the clones replay the world's own noise, so the cost of the chosen candidate over the
    # decision period is exactly what the real decision then costs (clones are bit-identical).
    env = HavenNavEnv()
    obs, info = env.reset(options={"map_seed": 4, "episode_seed": 2})
    oracle = OraclePolicy(fair=False, w_time=0.0)
    oracle.attach(env)
    for _ in range(8):
        costs = oracle.costs(obs)
        action = min(costs, key=costs.get)
        obs, _, term, trunc, info = env.step(action)
        assert info["cost"] == pytest.approx(costs[action])
        if term or trunc:
            break


def test_the_oracles_continuation_is_the_goal_selector_run_on_for_the_rest_of_the_horizon():
    # fair=False, w_time=0: at every decision the cost of choosing the goal with a continuation of 2H is
    # exactly the exposure of the real env's next three goal decisions (fewer at the episode's end), and no
    # cost is below the same oracle's without the continuation (the same noise, a longer horizon).
    env = HavenNavEnv()
    obs, info = env.reset(options={"map_seed": 27, "episode_seed": 2})
    rollout = OraclePolicy(fair=False, w_time=0.0, continuation=2 * env.config.candidates.decision_steps)
    rollout.attach(env)
    plain = OraclePolicy(fair=False, w_time=0.0)
    plain.attach(env)
    predicted, exposed = [], []
    while True:
        longer, shorter = rollout.costs(obs), plain.costs(obs)
        assert set(longer) == set(shorter) and all(longer[a] >= shorter[a] for a in longer)
        predicted.append(longer[0])
        obs, _, term, trunc, info = env.step(0)
        exposed.append(info["cost"])
        if term or trunc:
            break
    assert sum(exposed) > 0, "the scene has an agent seen"
    assert predicted == pytest.approx([sum(exposed[k : k + 3]) for k in range(len(exposed))])
    with pytest.raises(ValueError, match="continuation"):
        OraclePolicy(continuation=-1)


def test_the_oracles_samples_average_the_draws_one_sample_oracle_makes_in_turn():
    env = HavenNavEnv()
    obs, info = env.reset(options={"map_seed": 27, "episode_seed": 2})
    for _ in range(6):  # into the part of the episode where an enemy comes near
        obs, *_ = env.step(0)
    single, double = OraclePolicy(lookahead=12), OraclePolicy(lookahead=12, samples=2)
    single.attach(env)
    double.attach(env)
    first, second, mean = single.costs(obs), single.costs(obs), double.costs(obs)
    assert mean == pytest.approx({a: (first[a] + second[a]) / 2 for a in first})
    assert first != second, "two draws of the enemies' noise cost differently here"
    for bad in ({"samples": 0}, {"samples": 2, "fair": False}):
        with pytest.raises(ValueError, match="samples"):
            OraclePolicy(**bad)


# -- hysteresis by identity, pipelines in checkpoints -------------------------------------------------------


def test_prev_action_names_the_slot_of_the_same_candidate_after_a_re_sort():
    env = HavenNavEnv(paper_env(EnvConfig()))
    obs, info = env.reset(options={"map_seed": 3, "episode_seed": 1})
    moved = 0
    for _ in range(12):
        valid = np.flatnonzero(obs["obs_mask"])
        action = int(valid[-1])
        chosen = int(env.cands.ids[action])
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
        prev = info["prev_action"]
        if prev is not None:
            assert env.cands.ids[prev] == chosen, "the bonus goes to the same obstacle, not the same slot"
            moved += prev != action
        else:
            assert env.cands.slot_of(chosen) is None
    assert moved, "the scene should re-sort a previous choice into another slot at least once"


def test_a_pipeline_record_round_trips_and_guards_its_feature_names():
    env = EnvConfig()
    record = pipeline_record(env)
    assert record["feature_names"] == list(LOOKAHEAD_FEATURE_NAMES)
    other_world = dataclasses.replace(env, world=dataclasses.replace(env.world, n_enemies=(7, 7)))
    back = env_from_record(record, other_world)
    assert back.world.n_enemies == (7, 7) and back.candidates == env.candidates and back.tracker == "hiding"
    assert back.hiding == env.hiding and back.hiding.heading_spread == (-1.0, 0.0, 1.0)
    older = {**record, "hiding": {k: v for k, v in record["hiding"].items() if k != "heading_spread"}}
    assert env_from_record(older, env).hiding.heading_spread == (), "recorded before the option: constant velocity"
    drift = dataclasses.replace(env, candidates=dataclasses.replace(env.candidates, feature_heading_spread=(-1.0, 0.0, 1.0)))
    assert env_from_record(pipeline_record(drift), env).candidates.feature_heading_spread == (-1.0, 0.0, 1.0)
    before = {**record, "candidates": {k: v for k, v in record["candidates"].items() if k != "feature_heading_spread"}}
    assert env_from_record(before, drift).candidates.feature_heading_spread == (), "the features' too"
    assert env_from_record(None, env) == paper_env(env), "a checkpoint from before records is the paper's"
    with pytest.raises(ConfigError, match="features"):
        env_from_record({**record, "feature_names": record["feature_names"][::-1]}, env)
    with pytest.raises(ConfigError, match="lacks"):
        env_from_record({"candidates": record["candidates"]}, env)


def test_paper_configuration_is_sections_two_and_three():
    paper = method_env("haven-paper", EnvConfig())
    assert method_env("haven", EnvConfig()) == EnvConfig()
    assert (paper.candidates.generator, paper.candidates.features) == ("paper", "paper")
    assert (paper.candidates.max_candidates, paper.candidates.decision_steps) == (9, 20)
    assert paper.reward.shaping == "paper" and paper.tracker == "pf"
    # The paper's prices of a seen step and a contact, whatever the default's or a command line's.
    assert (paper.reward.w_exposed, paper.reward.w_collision) == (2.0, 5.0) != (30.0, 15.0) == (
        EnvConfig().reward.w_exposed, EnvConfig().reward.w_collision
    )
    priced = dataclasses.replace(EnvConfig(), reward=dataclasses.replace(EnvConfig().reward, w_exposed=9.0))
    assert method_env("haven-paper", priced).reward == paper.reward
    obs, _ = HavenNavEnv(paper).reset(options={"map_seed": 0, "episode_seed": 0})
    assert obs["obs"].shape == (9, 3, 16)
    obs, _ = HavenNavEnv().reset(options={"map_seed": 0, "episode_seed": 0})
    assert obs["obs"].shape == (9, 3, 23)
