"""The 3D-transfer loop: bridge + simulated robot over real Zenoh sessions on loopback (scouting off, a free
port per test), the DTQN weights file, the stale-input watchdog, the enemies message, key names, the LiDAR."""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import shapely
import torch
import zenoh

from actors.bridge import ros_msgs
from actors.bridge.config import BridgeConfig, ros_topic_key
from actors.bridge.enemies import decode_enemies, encode_enemies
from actors.bridge.planner import BridgePlanner, make_selector
from actors.bridge.zenoh_io import Bridge
from actors.bridge.polygen import sample_prism_cloud
from actors.bridge.sim_robot import (
    LidarConfig,
    SimRobot,
    SimRobotConfig,
    decode_result,
    drive_in_process,
    open_robot_session,
    run_sim_robot,
    sim_for_bridge,
)
from actors.world import WorldMap, generate_map
from common.candidates import WAIT_ID
from common.checkpoint import CheckpointError, save_checkpoint
from common.config import EnvConfig, ModelConfig, WorldConfig, ZenohConfig
from common.features import feature_names
from common.geometry import EnemyState
from common.model import DTQN, model_to_dict, select_subgoal
from common.pipeline import pipeline_record
from common.wire import WireError
from common.zenoh_session import free_tcp_endpoint, open_session

DEADLINE = 60.0  # bounds a hang only (a loaded 2-core machine is slow); nothing here asserts speed


def wait_until(condition: Callable[[], bool], what: str, timeout: float = DEADLINE) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.005)


@pytest.fixture
def zcfg() -> ZenohConfig:
    return ZenohConfig(endpoint=free_tcp_endpoint())


@pytest.fixture
def sessions(zcfg: ZenohConfig) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """(robot side, listening like zenoh-bridge-ros2dds; bridge side, connecting)."""
    robot = open_robot_session(zcfg)
    bridge = open_session(zcfg, "bridge")
    try:
        yield robot, bridge
    finally:
        bridge.close()
        robot.close()


def goal_bridge(**overrides) -> BridgeConfig:
    return BridgeConfig(selector="goal", progress_seconds=0.0, **overrides)


# ------------------------------------------------------------------------------------------- end to end


def test_public_names_are_importable_from_the_package() -> None:
    import actors.bridge
    from actors.bridge import config, enemies, planner, zenoh_io

    modules = {"config": config, "enemies": enemies, "planner": planner, "zenoh_io": zenoh_io}
    for name in actors.bridge.__all__:
        assert getattr(actors.bridge, name) is getattr(modules[actors.bridge._MODULE_OF[name]], name)
    with pytest.raises(AttributeError):
        actors.bridge.no_such_name  # noqa: B018


def test_sim_robot_and_bridge_reach_the_goal_over_zenoh_on_custom_keys(sessions) -> None:
    robot_session, bridge_session = sessions
    # Non-default names everywhere: the run only works if every key is taken from the config.
    cfg = goal_bridge(
        namespace="/robot7", cloud_topic="/lidar/points", odom_topic="odometry/filtered", cmd_vel_topic="nav/cmd_vel",
        goal_topic="goal", enemies_key="arena/enemies", status_key="robot7/haven/status", trigger="cloud",
    )  # fmt: skip
    assert cfg.keys() == {
        "cloud": "robot7/lidar/points", "odom": "robot7/odometry/filtered", "cmd_vel": "robot7/nav/cmd_vel",
        "goal": "robot7/goal", "enemies": "arena/enemies", "status": "robot7/haven/status",
    }  # fmt: skip
    # Map 1: the straight line from start to goal crosses two obstacles, so the robot must perceive them.
    robot_cfg = sim_for_bridge(SimRobotConfig(map_seed=1, lockstep=True, result_key="robot7/sim/result"), cfg)
    results: list[dict] = []
    default_traffic: list[str] = []
    watchers = [
        bridge_session.declare_subscriber("robot7/sim/result", lambda s: results.append(decode_result(s.payload.to_bytes()))),
        bridge_session.declare_subscriber("cmd_vel", lambda s: default_traffic.append(str(s.key_expr))),
        bridge_session.declare_subscriber("points", lambda s: default_traffic.append(str(s.key_expr))),
    ]
    bridge = Bridge(cfg, bridge_session)
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    thread.start()
    try:
        returned = run_sim_robot(robot_cfg, robot_session, stop)
        wait_until(lambda: results, "the result message")
    finally:
        stop.set()
        thread.join(timeout=DEADLINE)
        bridge.close()
        for watcher in watchers:
            watcher.undeclare()
    result = results[0]
    assert result == returned
    assert result["success"] and not result["collision"] and result["map_seed"] == 1
    assert result["missed_commands"] == 0 and result["malformed_commands"] == 0
    stats = bridge.stats
    assert stats["periods"] >= result["steps"] and stats["clouds"] >= result["steps"]
    assert stats["decisions"] >= 2 and stats["track_periods"] > 0.9 * result["steps"]
    assert not [k for k, v in stats.items() if v and (k.startswith("dropped") or k in ("perception_errors", "sync_timeouts"))]
    assert default_traffic == []
    # What the bridge perceived is real: every obstacle it holds lies on a true obstacle of the map.
    truth = [shapely.Polygon(p) for p in generate_map(WorldConfig(), 1).obstacles]
    perceived = [shapely.Polygon(p) for p in bridge.planner.obstacles.polygons]
    assert perceived
    for polygon in perceived:
        assert max(t.buffer(0.1).intersection(polygon).area for t in truth) >= 0.9 * polygon.area


def test_lockstep_over_zenoh_equals_the_in_process_run() -> None:
    """Zenoh may deliver different keys out of order; pairing by stamp must make the run exact anyway."""
    from actors.bridge.sim_robot import run_bridged_episode

    cfg = goal_bridge()
    robot_cfg = SimRobotConfig(map_seed=0)  # obstacles in the way, enemies about
    over_zenoh, stats = run_bridged_episode(cfg, robot_cfg)
    direct = drive_in_process(SimRobot(robot_cfg), BridgePlanner(cfg))
    assert {k: over_zenoh[k] for k in direct} == direct
    assert stats["periods"] == direct["steps"]


# ------------------------------------------------------------------------------------------------- DTQN


class RecordingSelector:
    """Delegates to the real selector and keeps what it saw and chose."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.calls: list[tuple[dict, dict, int]] = []

    def reset(self) -> None:
        self.inner.reset()

    def env_config(self, base):
        return self.inner.env_config(base)

    def select(self, obs, info) -> int:
        choice = self.inner.select(obs, info)
        self.calls.append(({k: v.copy() for k, v in obs.items()}, dict(info), choice))
        return choice


@pytest.mark.parametrize("schema", ["exposure", "lookahead", "imagined"])
def test_dtqn_weights_file_loads_and_drives_valid_decisions(tmp_path, schema: str) -> None:
    torch.manual_seed(3)
    width = len(feature_names(schema))
    model_cfg = ModelConfig(features=schema, n_features=width)
    model = DTQN(model_cfg)
    path = tmp_path / "checkpoint.pt"
    # Features predicted along heading hypotheses: the bridge lays them out from its own period and world.
    env = EnvConfig()
    env.candidates = dataclasses.replace(env.candidates, features=schema, feature_heading_spread=(-1.0, 0.0, 1.0))
    pipeline = pipeline_record(env)
    save_checkpoint(path, {"dqn": {"model": model_to_dict(model_cfg), "online": model.state_dict(), "updates": 0}, "pipeline": pipeline})
    cfg = BridgeConfig(selector="dtqn", checkpoint=str(path), progress_seconds=0.0)
    selector = RecordingSelector(make_selector(cfg))
    robot = SimRobot(SimRobotConfig(map_seed=2, world=WorldConfig(max_steps=60)))
    planner = BridgePlanner(cfg, selector)
    # Construction makes one throwaway decision (the first pass through numba and torch is slow) and forgets it.
    assert len(selector.calls) == 1 and selector.calls[0][0]["obs"].shape == (9, 3, width)
    assert (planner.decision_count, planner.frames, len(planner.obstacles)) == (0, 0, 0)
    assert planner.goal.tolist() == list(cfg.goal), "the configured goal, not the made-up scene's"
    assert planner.decision is None and planner.periods == 0
    selector.calls.clear()
    drive_in_process(robot, planner)
    assert planner.invalid_choices == 0
    assert len(selector.calls) >= 3  # the first decision, then every H = 8 periods
    assert planner.candidates == env.candidates and planner.tracker is not None, "the checkpoint's pipeline"
    policy = selector.inner
    for n, (obs, info, choice) in enumerate(selector.calls):
        assert obs["obs"].shape == (9, 3, width) and obs["obs"].dtype == np.float32
        assert obs["pad_mask"].tolist() == [[0, 0, 1], [0, 1, 1], [1, 1, 1]][min(n, 2)]
        assert obs["obs_mask"][0] == 1 and obs["obs_mask"][choice] == 1
        q = policy.q_values(obs)
        assert np.isfinite(q).all()
        # The choice is the DTQN's (masked argmax with the hysteresis bonus), not a fallback.
        assert choice == select_subgoal(q, obs["obs_mask"], info["prev_action"], cfg.hysteresis)
        valid = obs["obs_mask"].astype(bool)
        assert np.allclose(obs["obs"][valid, -1, 0:2], obs["obs"][0, -1, 0:2])  # each candidate row: the robot's x, y
        chances = obs["obs"][valid, -1, 16:18]  # path_seen, stay_seen: mean chances
        assert ((chances >= 0) & (chances <= 1)).all()
        if schema != "exposure":
            via_seen, via_time = obs["obs"][valid, -1, 21], obs["obs"][0, -1, 22]
            assert ((via_seen >= 0) & (via_seen <= 15)).all()
            straight = obs["obs"][0, -1, 6] / cfg.v_ref
            if schema == "lookahead":  # the goal's route is the straight line: its time is d_goal at the speed cap
                assert via_time == pytest.approx(straight, rel=1e-5)
            else:  # the tracker's own route to the goal, imagined: no faster than that line into the goal's disc
                assert via_time >= straight - cfg.goal_radius / cfg.v_ref - cfg.period


def test_dtqn_selector_reports_unusable_weights(tmp_path) -> None:
    with pytest.raises(ValueError, match="needs a checkpoint"):
        make_selector(BridgeConfig(selector="dtqn"))
    with pytest.raises(CheckpointError, match="no checkpoint"):
        make_selector(BridgeConfig(selector="dtqn", checkpoint=str(tmp_path / "missing.pt")))
    # A network that reads the paper's 16 features, recorded with the default pipeline (23 features).
    model_cfg = ModelConfig(features="paper", n_features=16)
    path = tmp_path / "mismatch.pt"
    record = pipeline_record(EnvConfig())
    save_checkpoint(path, {"dqn": {"model": model_to_dict(model_cfg), "online": DTQN(model_cfg).state_dict()}, "pipeline": record})
    with pytest.raises(ValueError, match="reads 16 features"):
        make_selector(BridgeConfig(selector="dtqn", checkpoint=str(path)))


# ----------------------------------------------------------------------------------------- stale inputs


@pytest.mark.parametrize("trigger", ["timer", "cloud"])
def test_stale_or_missing_inputs_give_a_zero_twist(sessions, trigger: str) -> None:
    robot_session, bridge_session = sessions
    cfg = goal_bridge(period=0.05, stale_timeout=0.3, t_pers=1, trigger=trigger)
    twists: list[tuple[float, float]] = []
    watcher = robot_session.declare_subscriber(cfg.keys()["cmd_vel"], lambda s: twists.append(ros_msgs.decode_twist(s.payload.to_bytes())))
    publishers = {name: robot_session.declare_publisher(cfg.keys()[name]) for name in ("odom", "cloud", "enemies")}
    messages = SimRobot(SimRobotConfig(map_seed=0)).messages()  # a robot standing at the start, 25 m from the goal
    bridge = Bridge(cfg, bridge_session)
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    thread.start()
    try:
        wait_until(lambda: len(twists) >= 3, "twists before any input")
        assert set(twists) == {(0.0, 0.0)}
        wait_until(lambda: all(p.matching_status.matching for p in publishers.values()), "the bridge's subscribers")

        def fed_until(condition: Callable[[], bool], what: str) -> None:
            last_put = [-math.inf]

            def feeding() -> bool:
                if time.monotonic() - last_put[0] >= cfg.period:  # a 20 Hz robot
                    for name, publisher in publishers.items():
                        publisher.put(messages[name])
                    last_put[0] = time.monotonic()
                return condition()

            wait_until(feeding, what)

        fed_until(lambda: any(v > 0 for v, _ in twists), "a driving twist while inputs are fresh")
        assert bridge.last_command.state == "track"
        stale_before = bridge.stats["stale_periods"]
        stopped_at = len(twists)
        wait_until(lambda: len(twists) > stopped_at and twists[-1] == (0.0, 0.0), "a zero twist once inputs stop")
        last = len(twists)
        wait_until(lambda: len(twists) >= last + 3, "more watchdog twists")
        assert set(twists[last:]) == {(0.0, 0.0)}
        assert bridge.stats["stale_periods"] > stale_before and bridge.last_command.state == "stale"
        fed_until(lambda: twists[-1][0] > 0, "driving again when inputs return")
        stop.set()
        thread.join(timeout=DEADLINE)
        wait_until(lambda: twists[-1] == (0.0, 0.0), "the zero twist of a stopping bridge")
    finally:
        stop.set()
        thread.join(timeout=DEADLINE)
        bridge.close()
        watcher.undeclare()
        for publisher in publishers.values():
            publisher.undeclare()


# ------------------------------------------------------------------------------------------ enemies message


def enemies_payload(*entries: dict, **extra) -> bytes:
    return msgpack.packb({"v": 1, "enemies": list(entries), **extra})


GUARD = {"x": 3.0, "y": 4.0, "heading": 0.5}


def test_enemies_message_defaults_and_widening() -> None:
    report = decode_enemies(enemies_payload(GUARD, {**GUARD, "x": 6.0, "vx": 0.1, "vy": -0.2, "fov_range": 7.0, "id": 3}, stamp=2.5))
    state = report.state
    assert state.count == 2 and report.stamp == 2.5
    np.testing.assert_allclose(state.pos, [[3.0, 4.0], [6.0, 4.0]])
    np.testing.assert_allclose(state.aperture, math.radians(60.0))
    np.testing.assert_allclose(report.velocity, [[0.3 * math.cos(0.5), 0.3 * math.sin(0.5)], [0.1, -0.2]])
    assert (state.fov_range, state.ring_range, report.widened) == (7.0, 1.5, True)
    assert decode_enemies(enemies_payload()).state.count == 0
    sent = EnemyState(np.array([[1.0, 2.0]]), np.array([0.3]), np.array([1.1]), 4.0, 1.0)
    back = decode_enemies(encode_enemies(sent, np.array([[0.2, 0.1]]), stamp=1.0))
    np.testing.assert_allclose(back.state.pos, sent.pos)
    assert (back.state.fov_range, back.state.ring_range, back.widened) == (4.0, 1.0, False)
    np.testing.assert_allclose(back.velocity, [[0.2, 0.1]])


BAD_ENEMIES = {
    "not_msgpack": b"\xc1",
    "not_map": msgpack.packb([1, 2]),
    "version": msgpack.packb({"v": 2, "enemies": []}),
    "missing_key": enemies_payload({"x": 1.0, "y": 2.0}),
    "type": enemies_payload({**GUARD, "x": "left"}),
    "non_finite": enemies_payload({**GUARD, "heading": float("nan")}),
    "range": enemies_payload({**GUARD, "aperture": 7.0}),
    "oversized": b"\x00" * (1 << 17),
}


@pytest.mark.parametrize("reason", sorted(BAD_ENEMIES))
def test_bad_enemies_message_is_rejected_with_its_reason(reason: str) -> None:
    with pytest.raises(WireError) as info:
        decode_enemies(BAD_ENEMIES[reason])
    assert info.value.reason == reason
    with pytest.raises(WireError, match="range"):
        decode_enemies(enemies_payload(*[GUARD] * 3), max_enemies=2)


def test_bridge_drops_and_counts_bad_enemies_messages_over_zenoh(sessions) -> None:
    robot_session, bridge_session = sessions
    cfg = goal_bridge(t_pers=1, enemies_timeout=600.0)
    bridge = Bridge(cfg, bridge_session)
    publisher = robot_session.declare_publisher(cfg.keys()["enemies"])
    inbox = bridge._inputs["enemies"]
    try:
        wait_until(lambda: publisher.matching_status.matching, "the bridge's enemies subscriber")

        def deliver(payload: bytes) -> None:
            before = inbox.received
            publisher.put(payload)
            wait_until(lambda: inbox.received > before, "the enemies message")
            bridge.step()

        deliver(enemies_payload(GUARD, {**GUARD, "y": 9.0, "ring_range": 2.0}))
        assert bridge.enemies.state.count == 2 and bridge.enemies.state.ring_range == 2.0
        for payload in BAD_ENEMIES.values():
            deliver(payload)
        assert bridge.enemies.state.count == 2  # the last good message still holds
        assert bridge.stats["enemy_messages"] == 1 and bridge.stats["enemies_widened"] == 1
        assert bridge.stats["dropped_enemies"] == len(BAD_ENEMIES)
        for reason in BAD_ENEMIES:
            assert bridge.stats[f"dropped_enemies_{reason}"] == 1, reason
    finally:
        publisher.undeclare()
        bridge.close()


class SteppedClock:
    """The bridge module's `time`, with a monotonic clock the test moves, so ages are exact on any machine."""

    def __init__(self) -> None:
        self.now = 1_000.0

    def monotonic(self) -> float:
        return self.now

    def __getattr__(self, name: str):
        return getattr(time, name)


def test_enemies_are_forgotten_after_their_timeout(sessions, monkeypatch) -> None:
    import actors.bridge.zenoh_io as zenoh_io

    clock = SteppedClock()
    monkeypatch.setattr(zenoh_io, "time", clock)
    robot_session, bridge_session = sessions
    bridge = Bridge(goal_bridge(enemies_timeout=0.5), bridge_session)
    try:
        bridge._inputs["enemies"].put(enemies_payload(GUARD))
        clock.now += 0.5  # as old as the timeout allows
        bridge.step()
        assert bridge.enemies is not None
        clock.now += 0.01
        bridge.step()
        assert bridge.enemies is None and bridge.stats["enemies_expired"] == 1
    finally:
        bridge.close()


def test_odometry_goal_and_enemies_share_the_world_to_map_transform(sessions) -> None:
    _, bridge_session = sessions
    bridge = Bridge(goal_bridge(odom_to_map=(1.0, 2.0, math.pi / 2)), bridge_session)
    try:
        bridge._inputs["odom"].put(ros_msgs.serialize(ros_msgs.make_odometry(1.0, 0.0, 0.0, vx=1.0)))
        bridge._inputs["goal"].put(ros_msgs.pose_stamped_cdr(0.0, 1.0))
        bridge._inputs["enemies"].put(enemies_payload({"x": 2.0, "y": 0.0, "heading": 0.0, "vx": 0.3, "vy": 0.0}))
        bridge.step()
        pose = bridge.pose
        assert (pose.x, pose.y, pose.yaw, pose.vx, pose.vy) == pytest.approx((1.0, 3.0, math.pi / 2, 0.0, 1.0))
        np.testing.assert_allclose(bridge.planner.goal, [0.0, 2.0], atol=1e-12)
        np.testing.assert_allclose(bridge.enemies.state.pos, [[1.0, 4.0]], atol=1e-12)
        np.testing.assert_allclose(bridge.enemies.state.heading, [math.pi / 2])
        np.testing.assert_allclose(bridge.enemies.velocity, [[0.0, 0.3]], atol=1e-12)
    finally:
        bridge.close()


# ---------------------------------------------------------------------------------------------- key names


def test_ros_topic_keys_follow_zenoh_bridge_ros2dds() -> None:
    assert ros_topic_key("", "cmd_vel") == "cmd_vel"
    assert ros_topic_key("/", "/cmd_vel") == "cmd_vel"
    assert ros_topic_key("/robot1", "/cmd_vel") == "robot1/cmd_vel"  # the namespace applies to absolute topics too
    assert ros_topic_key("robot1/", "scan/points") == "robot1/scan/points"
    assert ros_topic_key("robot1", "") == ""
    for bad in ("scan//points", "points/*", "a b", "odom#1"):
        with pytest.raises(ValueError, match="key"):
            ros_topic_key("", bad)
    with pytest.raises(ValueError, match="cloud_topic"):
        BridgeConfig(cloud_topic="")
    with pytest.raises(ValueError, match="enemies_key"):
        BridgeConfig(enemies_key="haven/*")
    assert BridgeConfig(enemies_key="", goal_topic="").keys()["enemies"] == ""
    with pytest.raises(ValueError, match="trigger"):
        BridgeConfig(trigger="sometimes")


# ------------------------------------------------------------------------------------------------ planner


def test_planner_holds_still_without_goal_during_warmup_and_at_the_goal() -> None:
    cfg = goal_bridge(goal=None)
    planner = BridgePlanner(cfg)
    away = ros_msgs.OdometryPose(-4.0, -4.0, 0.0, 0.0, 0.0)
    assert planner.act(away).state == "no_goal"
    assert planner.set_goal((14.0, 14.0)) and not planner.set_goal((14.001, 14.0))
    wall = [(np.array([[0.0, -6.0], [0.5, -6.0], [0.5, -2.0], [0.0, -2.0]]), 0.0, 1.0)]
    cloud = sample_prism_cloud(wall, (away.x, away.y, away.yaw), 3000, np.random.default_rng(0))
    for frame in range(cfg.t_pers):
        assert planner.act(away).state == "warmup"
        planner.perceive(cloud, (away.x, away.y, away.yaw))
    command = planner.act(away)
    assert command.state == "track" and command.v > 0 and planner.decision_count == 1
    assert len(planner.obstacles) == 1
    assert planner.act(ros_msgs.OdometryPose(13.5, 13.5, 0.0, 0.0, 0.0)).state == "arrived"


class WaitSelector:
    """Waits whenever it may (slot 1, the wait candidate), else heads for the goal."""

    def reset(self) -> None:
        pass

    def select(self, obs, info) -> int:
        return 1 if obs["obs_mask"][1] else 0


def test_the_wait_candidate_holds_the_robot_where_it_stands() -> None:
    base = goal_bridge()
    cfg = dataclasses.replace(base, candidates=dataclasses.replace(base.candidates, wait=True))
    planner = BridgePlanner(cfg, WaitSelector())
    pose = ros_msgs.OdometryPose(-4.0, -4.0, 0.0, 0.0, 0.0)
    wall = [(np.array([[0.0, -6.0], [0.5, -6.0], [0.5, -2.0], [0.0, -2.0]]), 0.0, 1.0)]
    cloud = sample_prism_cloud(wall, (pose.x, pose.y, pose.yaw), 3000, np.random.default_rng(0))
    for _ in range(cfg.t_pers):
        planner.act(pose)
        planner.perceive(cloud, (pose.x, pose.y, pose.yaw))
    command = planner.act(pose)
    assert planner.decision.candidate_id == WAIT_ID and command.state == "track"
    assert (command.v, command.omega) == (0.0, 0.0), "nobody about: it holds still"
    elsewhere = ros_msgs.OdometryPose(-3.0, -4.0, 0.0, 0.0, 0.0)
    assert planner.act(elsewhere).v == 0.0, "it waits where it is now, not where the decision began"


def test_enemy_bodies_are_not_obstacles() -> None:
    pose = (0.0, 0.0, 0.0)
    enemy_xy = np.array([3.0, 0.0])
    body = enemy_xy + 0.25 * np.column_stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)])
    cloud = sample_prism_cloud([(body, 0.0, 1.7)], pose, 2000, np.random.default_rng(1))
    report = decode_enemies(enemies_payload({"x": 3.0, "y": 0.0, "heading": math.pi}))
    for clear_radius, expected in ((0.0, 1), (0.5, 0)):
        planner = BridgePlanner(goal_bridge(t_pers=1, enemy_clear_radius=clear_radius))
        planner.perceive(cloud, pose, report)
        assert len(planner.obstacles) == expected


# -------------------------------------------------------------------------------------------------- LiDAR


def test_simulated_lidar_returns_only_visible_surfaces() -> None:
    square = lambda cx, cy, h: np.array([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])
    front, hidden = square(0.0, -4.0, 1.0), square(4.0, -4.0, 0.3)  # hidden sits in front's shadow
    world = WorldConfig(n_enemies=(0, 0))
    cfg = SimRobotConfig(world=world, start_yaw=0.0, lidar=LidarConfig(range_noise=0.005, dropout=0.1))
    robot = SimRobot(cfg, WorldMap((front, hidden), world.bounds))
    robot.heights = np.array([2.0, 1.0])  # the hidden one is lower: no beam clears the front one and lands on it
    points = robot.scan()
    assert points.shape == (16, 720, 3)
    flat = points.reshape(-1, 3)
    returns = flat[np.isfinite(flat).all(axis=1)]
    assert 0.1 <= 1 - len(returns) / len(flat) < 0.6  # dropouts plus upward rays that hit nothing in range
    xy = returns[:, :2] + np.array(world.start)  # robot at the start, facing +x: robot frame = world shifted
    on_ground = np.abs(returns[:, 2]) < 0.01
    on_front = shapely.distance(shapely.Polygon(front).exterior, shapely.points(xy)) < 0.03
    on_wall = np.minimum.reduce([xy[:, 0] + 5, 15 - xy[:, 0], xy[:, 1] + 5, 15 - xy[:, 1]]) < 0.03
    assert on_ground.any() and on_front.any() and on_wall.any()
    assert (on_ground | on_front | on_wall).all()  # nothing floats in free space
    assert np.all(xy[on_front & ~on_ground, 0] <= -1.0 + 0.03)  # only the face toward the robot, never the far side
    assert np.all(returns[on_front, 2] <= 2.0 + 0.03)  # nothing above the obstacle's top
    assert not np.any(shapely.distance(shapely.Polygon(hidden), shapely.points(xy)) < 0.1)  # in the shadow: unseen
    sensor = np.array([0.0, 0.0, cfg.lidar.mount_height])
    assert np.all(np.linalg.norm(returns - sensor, axis=1) <= cfg.lidar.max_range + 0.03)


def test_simulated_robot_is_a_unicycle_with_a_speed_loop() -> None:
    robot = SimRobot(SimRobotConfig(map_seed=0, start_yaw=0.0, accel_max=2.0, omega_max=3.0))
    start = robot.world.position.copy()
    robot.apply(1.0, 10.0)  # omega saturates at 3 rad/s; speed rises by at most 2 m/s^2 x 0.25 s
    assert robot.yaw == pytest.approx(0.75)
    assert robot.speed == pytest.approx(0.5)
    robot.apply(1.0, 0.0)
    moved = robot.world.position - start
    assert np.hypot(*moved) == pytest.approx(0.5 * 0.25, abs=1e-6)  # pymunk: a command moves the body a step later
    assert math.atan2(moved[1], moved[0]) == pytest.approx(0.75, abs=0.05)
    robot.apply(float("nan"), 0.0)
    assert robot.invalid_commands == 1
    odometry = ros_msgs.odometry_pose(ros_msgs.decode_odometry(robot.messages()["odom"]))
    assert (odometry.x, odometry.y) == pytest.approx(tuple(robot.world.position))
    assert odometry.yaw == pytest.approx(0.75)


def test_deploy_config_for_zenoh_bridge_ros2dds_parses_and_matches_the_defaults() -> None:
    path = Path(__file__).resolve().parents[1] / "deploy" / "bridge" / "zenoh-bridge-ros2dds.json5"
    config = zenoh.Config.from_file(str(path))
    assert config.get_json("scouting/multicast/enabled") == "false" and config.get_json("scouting/gossip/enabled") == "false"
    allow = json.loads(config.get_json("plugins/ros2dds/allow"))
    defaults = BridgeConfig()
    assert allow["publishers"] == ["/" + defaults.cloud_topic, "/" + defaults.odom_topic, "/" + defaults.goal_topic]
    assert allow["subscribers"] == ["/" + defaults.cmd_vel_topic]
