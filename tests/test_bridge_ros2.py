"""The bridge's rclpy transport against real ROS 2 nodes over DDS (Fast DDS, this machine only), and the Zenoh
transport fed with rclpy's own CDR on zenoh-bridge-ros2dds's key names.

DDS stays on this machine (ROS_LOCALHOST_ONLY=1 and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and every test
gets its own ROS_DOMAIN_ID, so parallel runs do not meet. Deadlines bound hangs only; nothing here asserts speed.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", exc_type=ModuleNotFoundError)  # CI installs the ros2 extra: this runs there

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import PointCloud2, PointField  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402

from actors.bridge import ros_msgs  # noqa: E402
from actors.bridge.config import BridgeConfig  # noqa: E402
from actors.bridge.polygen import sample_prism_cloud  # noqa: E402
from actors.bridge.ros2_config import Ros2Config  # noqa: E402
from actors.bridge.ros2_transport import Ros2Bridge, Ros2Node, qos  # noqa: E402
from actors.bridge.zenoh_io import Bridge  # noqa: E402

DEADLINE = 240.0  # bounds a hang only: two processes importing torch on a loaded 2-core machine are slow
ROOT = Path(__file__).resolve().parents[1]
_domains = itertools.count()


def wait_until(condition: Callable[[], bool], what: str, timeout: float = DEADLINE) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture
def domain(monkeypatch) -> int:
    """A DDS domain of this test alone (by process id and test), discovery on this machine only."""
    value = 1 + (os.getpid() * 7 + next(_domains)) % 200
    monkeypatch.setenv("ROS_DOMAIN_ID", str(value))
    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "1")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return value


@pytest.fixture
def ros_node(domain) -> Iterator[Callable[..., Ros2Node]]:
    """Makes nodes in the test's domain, each in its own context (its own DDS participant); closes them."""
    nodes: list[Ros2Node] = []

    def make(name: str, namespace: str = "") -> Ros2Node:
        nodes.append(Ros2Node(Ros2Config(node_name=name, namespace=namespace, domain_id=domain)))
        return nodes[-1]

    yield make
    for node in reversed(nodes):
        node.close()


class TwistLog:
    """What a base controller would hear on cmd_vel: every Twist, decoded by rclpy, with its arrival time."""

    def __init__(self, node, topic: str = "cmd_vel"):
        self.lock = threading.Lock()
        self.twists: list[tuple[float, float, float]] = []
        node.create_subscription(Twist, topic, self._put, qos("reliable", 100))

    def _put(self, msg: Twist) -> None:
        with self.lock:
            self.twists.append((time.monotonic(), msg.linear.x, msg.angular.z))

    def since(self, t: float) -> list[tuple[float, float, float]]:
        with self.lock:
            return [twist for twist in self.twists if twist[0] >= t]


def spawn(*args: str, domain: int) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), ROS_DOMAIN_ID=str(domain), ROS_LOCALHOST_ONLY="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", OMP_NUM_THREADS="1")  # fmt: skip
    return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def bridge_process(domain: int, *extra: str) -> subprocess.Popen:
    return spawn("actors", "--bridge", "ros2", "--transport", "rclpy", "--bridge.selector", "goal",
                 "--bridge.progress-seconds", "0", *extra, domain=domain)  # fmt: skip


def robot_process(domain: int, map_seed: int, *extra: str) -> subprocess.Popen:
    return spawn("actors.bridge.ros2_robot", "--robot.map-seed", str(map_seed), *extra, domain=domain)


def finish(process: subprocess.Popen, sig: int | None = signal.SIGTERM) -> tuple[int, str, str]:
    if sig is not None and process.poll() is None:
        process.send_signal(sig)
    try:
        out, err = process.communicate(timeout=DEADLINE)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
    return process.returncode, out, err


# ----------------------------------------------------------------------------------- two processes, DDS


@pytest.mark.slow
@pytest.mark.parametrize("map_seed", [0, 1, 2])  # map 1: the line to the goal crosses two obstacles
def test_robot_node_and_bridge_node_reach_the_goal_over_dds(domain, map_seed: int) -> None:
    """Lockstep: every step of the robot process is answered by the bridge process, over DDS. (A stale timeout
    longer than any pause: lockstep does not need the watchdog, the test below checks it.)"""
    bridge = bridge_process(domain, "--bridge.trigger", "cloud", "--bridge.stale-timeout", "60")
    robot = robot_process(domain, map_seed, "--robot.lockstep", "--robot.connect-timeout", str(DEADLINE),
                          "--robot.command-timeout", "60")  # fmt: skip
    code, out, err = finish(robot, sig=None)
    bridge_code, _, bridge_err = finish(bridge)
    assert code == 0, err[-3000:]
    assert bridge_code == 0, bridge_err[-3000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert result["map_seed"] == map_seed and result["success"] and not result["collision"], result
    assert result["missed_commands"] == 0 and result["malformed_commands"] == 0
    assert "Traceback" not in bridge_err and "dropped" not in bridge_err, bridge_err[-3000:]


@pytest.mark.slow
def test_bridge_watchdog_zeroes_the_twist_when_the_robot_dies_and_recovers_when_it_returns(domain, ros_node) -> None:
    observer = ros_node("observer").node
    twists = TwistLog(observer)
    bridge = bridge_process(domain, "--bridge.stale-timeout", "1.0")
    robot = robot_process(domain, 0)
    try:
        wait_until(lambda: any(v > 0 for _, v, _ in twists.since(0.0)), "the bridge driving the robot")
        robot.kill()  # SIGKILL: no goodbye on DDS, the messages just stop
        robot.wait()
        killed = time.monotonic()
        wait_until(lambda: any(v == 0 and w == 0 for _, v, w in twists.since(killed)), "a zero twist after the robot died")
        first_zero = next(t for t, v, w in twists.since(killed) if v == 0 and w == 0)
        assert first_zero - killed < 1.0 + 10.0  # within stale_timeout, give or take a loaded machine's slack
        quiet = time.monotonic()
        wait_until(lambda: len(twists.since(quiet)) >= 4, "the watchdog's twists while the robot is away")
        assert all(v == 0 and w == 0 for _, v, w in twists.since(quiet)), "nothing but zero twists from stale data"
        robot = robot_process(domain, 0)  # the robot comes back: a new episode, its stamps restart at 0
        back = time.monotonic()
        wait_until(lambda: any(v > 0 for _, v, _ in twists.since(back)), "driving again once the robot is back")
    finally:
        robot_code = finish(robot)[0]
        bridge_code, _, bridge_err = finish(bridge)
    assert bridge_code == 0 and "Traceback" not in bridge_err, bridge_err[-3000:]
    assert robot_code in (0, -signal.SIGTERM)
    assert twists.since(0.0)[-1][1:] == (0.0, 0.0), "a stopping bridge leaves the robot standing (acknowledged)"


# --------------------------------------------------------------------------------------- bad input, DDS


def header(frame_id: str, stamp: float) -> Header:
    return Header(stamp=Time(sec=math.floor(stamp), nanosec=round((stamp % 1) * 1e9)), frame_id=frame_id)


def xyz_cloud(points: np.ndarray, stamp: float, *, fields=("x", "y", "z"), point_step: int = 12, width: int | None = None) -> PointCloud2:
    """An rclpy PointCloud2 of float32 fields packed in order (data by numpy, not ros_msgs)."""
    data = np.ascontiguousarray(points, dtype="<f4").tobytes()
    n = len(points) if width is None else width
    return PointCloud2(
        header=header("base_link", stamp), height=1, width=n, is_bigendian=False, point_step=point_step,
        row_step=n * point_step, is_dense=False, data=data,
        fields=[PointField(name=name, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, name in enumerate(fields)],
    )  # fmt: skip


def odometry(x: float, y: float, stamp: float, yaw: float = 0.0) -> Odometry:
    msg = Odometry(header=header("odom", stamp), child_frame_id="base_link")
    msg.pose.pose = Pose(position=Point(x=x, y=y), orientation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
    return msg


WALL = sample_prism_cloud(
    [(np.array([[2.0, -1.0], [2.5, -1.0], [2.5, 1.0], [2.0, 1.0]]), 0.0, 1.0)], (0.0, 0.0, 0.0), 3000, np.random.default_rng(0)
)


class SteppedClock:
    """The bridge module's `time`, with a monotonic clock the test moves: input ages are exact however slowly
    DDS delivers on a loaded machine (the messages still cross DDS; only the watchdog's clock is the test's)."""

    def __init__(self) -> None:
        self.now = 1_000.0

    def monotonic(self) -> float:
        return self.now

    def __getattr__(self, name: str):
        return getattr(time, name)


def test_bad_input_over_dds_is_dropped_and_counted_and_never_drives(ros_node, monkeypatch) -> None:
    import actors.bridge.zenoh_io as zenoh_io

    clock = SteppedClock()
    monkeypatch.setattr(zenoh_io, "time", clock)
    cfg = BridgeConfig(selector="goal", goal=(8.0, 0.0), t_pers=1, stale_timeout=0.5, sync_timeout=0.0,
                       progress_seconds=0.0, ros2=Ros2Config(command_depth=100))  # fmt: skip
    bridge_node, robot = ros_node("haven_bridge"), ros_node("robot").node
    bridge = Ros2Bridge(cfg, bridge_node.node)
    twists = TwistLog(robot)
    pubs = {name: robot.create_publisher(kind, topic, qos("best-effort", 5)) for name, kind, topic in
            (("cloud", PointCloud2, "points"), ("odom", Odometry, "odom"), ("enemies", PoseArray, "enemies"))}  # fmt: skip
    # Both ends of cmd_vel matched: a volatile writer drops what it publishes before it sees the reader, and
    # the robot seeing the writer first does not mean the writer sees the robot.
    wait_until(lambda: all(p.get_subscription_count() for p in pubs.values()) and robot.count_publishers("/cmd_vel")
               and bridge._cmd.get_subscription_count(), "discovery")  # fmt: skip

    def deliver(name: str, msg) -> None:
        """Publish until the bridge's inbox has it (best effort may lose one), then run one control period."""
        inbox = bridge._inputs[name]
        before = inbox.received
        for _ in range(50):
            pubs[name].publish(msg)
            if wait_for(lambda: inbox.received > before, 0.5):
                break
        else:
            pytest.fail(f"the bridge never received the {name} message")
        bridge.step()

    try:
        stamp = 10.0
        deliver("odom", odometry(0.0, 0.0, stamp))
        deliver("cloud", xyz_cloud(WALL, stamp))
        assert bridge.last_command.state == "track" and bridge.last_command.v > 0, "good input drives"
        assert bridge.stats["clouds"] == 1 and bridge.stats["odoms"] == 1
        # Odometry: an older stamp than the newest is out of order, a NaN pose is malformed; neither moves the pose.
        good_pose = bridge.pose
        deliver("odom", odometry(5.0, 5.0, stamp - 1.0))
        assert bridge.stats["dropped_odom_out_of_order"] == 1 and bridge.pose == good_pose
        deliver("odom", odometry(float("nan"), 0.0, stamp + 1.0))
        assert bridge.stats["dropped_odom"] == 2 and bridge.pose == good_pose
        nan_and_inf = np.tile([[np.nan, 0.0, 1.0], [np.inf, 2.0, 0.5], [1.0, -np.inf, 0.5]], (10, 1))
        bad_clouds = {
            "missing field z": xyz_cloud(WALL[:, :2], stamp, fields=("x", "y"), point_step=8),
            "point_step shorter than its fields": xyz_cloud(WALL, stamp, point_step=8, width=len(WALL)),
            "data shorter than width x point_step": xyz_cloud(WALL[:10], stamp, width=len(WALL)),
            "only NaN and inf coordinates": xyz_cloud(nan_and_inf, stamp),
            "empty": xyz_cloud(np.zeros((0, 3)), stamp),
        }
        for what, cloud in bad_clouds.items():
            before = bridge.stats["dropped_cloud"]
            deliver("cloud", cloud)
            assert bridge.stats["dropped_cloud"] == before + 1, what
        assert bridge.stats["clouds"] == 1 and bridge.stats["perception_errors"] == 0
        nan_enemy = PoseArray(header=header("odom", stamp), poses=[Pose(position=Point(x=float("nan")))])
        deliver("enemies", nan_enemy)
        assert bridge.stats["dropped_enemies"] == 1 and bridge.enemies is None
        received = bridge._inputs["cloud"].received
        pubs["cloud"].publish(b"\x00\x01\x00\x00 not a point cloud")  # raw garbage: DDS carries it, the decoder refuses
        wait_until(lambda: bridge._inputs["cloud"].received > received, "the garbage bytes")
        bridge.step()
        assert bridge.stats["dropped_cloud"] == len(bad_clouds) + 1
        # Only bad input since the good cloud: once it is older than stale_timeout, nothing but zero twists.
        clock.now += cfg.stale_timeout + 0.01
        for _ in range(5):
            deliver("cloud", bad_clouds["only NaN and inf coordinates"])
            assert bridge.last_command.state == "stale"
        # One twist per period, reliable and in order: once all arrived, the last five are the stale periods'.
        wait_until(lambda: len(twists.since(0.0)) == bridge.stats["periods"], "every twist on DDS")
        assert all(v == 0 and w == 0 for _, v, w in twists.since(0.0)[-5:])
        # And good input drives again.
        deliver("odom", odometry(0.0, 0.0, stamp + 2.0))
        deliver("cloud", xyz_cloud(WALL, stamp + 2.0))
        assert bridge.last_command.state == "track" and bridge.last_command.v > 0
    finally:
        bridge.close()


def wait_for(condition: Callable[[], bool], timeout: float) -> bool:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def test_frames_and_topics_are_the_configured_ones(ros_node) -> None:
    cfg = BridgeConfig(
        selector="goal", t_pers=1, sync_timeout=0.0, progress_seconds=0.0, cloud_topic="lidar/points",
        odom_topic="/odometry/filtered", cmd_vel_topic="nav/cmd_vel", world_frame="odom", cloud_frame="base_link",
        ros2=Ros2Config(namespace="/robot7", enemies_topic="guards", status_topic="haven/status"),
    )  # fmt: skip
    bridge = Ros2Bridge(cfg, ros_node("haven_bridge", namespace="/robot7").node)
    try:
        assert bridge.topics == {
            "cloud": "/robot7/lidar/points", "odom": "/odometry/filtered", "goal": "/robot7/goal_pose",
            "enemies": "/robot7/guards", "cmd_vel": "/robot7/nav/cmd_vel", "status": "/robot7/haven/status",
        }  # fmt: skip
        robot = ros_node("robot").node
        twists = TwistLog(robot, "/robot7/nav/cmd_vel")
        statuses: list[dict] = []
        robot.create_subscription(String, "/robot7/haven/status", lambda m: statuses.append(json.loads(m.data)), qos("reliable", 10))
        cloud = robot.create_publisher(PointCloud2, "/robot7/lidar/points", qos("best-effort", 5))
        odom = robot.create_publisher(Odometry, "/odometry/filtered", qos("reliable", 5))  # reliable into best effort
        # Both directions: the status is published once, and a reliable writer drops it for a reader it has not met.
        wait_until(lambda: cloud.get_subscription_count() and odom.get_subscription_count()
                   and all(bridge.node.count_subscribers(bridge.topics[name]) for name in ("status", "cmd_vel")), "discovery")
        in_map_frame = odometry(0.0, 0.0, 1.0)
        in_map_frame.header.frame_id = "map"
        odom.publish(in_map_frame)
        wait_until(lambda: bridge._inputs["odom"].received, "the odometry in the wrong frame")
        bridge.step()
        assert bridge.stats["dropped_odom_frame"] == 1 and bridge.pose is None
        odom.publish(odometry(0.0, 0.0, 1.0))
        velodyne = xyz_cloud(WALL, 1.0)
        velodyne.header.frame_id = "velodyne"
        for msg, count in ((velodyne, 1), (xyz_cloud(WALL, 1.0), 2)):
            cloud.publish(msg)
            wait_until(lambda: bridge._inputs["cloud"].received >= count, "a cloud")
            bridge.step()
        assert bridge.stats["dropped_cloud_frame"] == 1 and bridge.stats["clouds"] == 1
        assert bridge.last_command.state == "track"
        wait_until(lambda: statuses and statuses[-1]["state"] == "track", "the status message (JSON)")
        assert statuses[-1]["cloud_stamp"] == 1.0 and statuses[-1]["cmd"] == [bridge.last_command.v, bridge.last_command.omega]
        wait_until(lambda: twists.since(0.0) and twists.since(0.0)[-1][1] > 0, "the twist on the namespaced topic")
    finally:
        bridge.close()


# ----------------------------------------------------------- Zenoh, with the bytes zenoh-bridge-ros2dds carries


def test_zenoh_transport_reads_rclpy_cdr_on_zenoh_bridge_ros2dds_keys() -> None:
    """What zenoh-bridge-ros2dds (namespace /robot1) puts on Zenoh is each DDS sample's CDR as the ROS node
    serialized it: here rclpy serializes, the Zenoh transport decodes, and rclpy reads the Twist it answers."""
    from actors.bridge.sim_robot import open_robot_session
    from common.config import ZenohConfig
    from common.zenoh_session import free_tcp_endpoint, open_session

    zcfg = ZenohConfig(endpoint=free_tcp_endpoint())
    robot, session = open_robot_session(zcfg), open_session(zcfg, "bridge")
    cfg = BridgeConfig(namespace="/robot1", selector="goal", goal=None, t_pers=1, sync_timeout=0.0, progress_seconds=0.0)
    bridge = Bridge(cfg, session)
    twists: list[bytes] = []
    watcher = robot.declare_subscriber("robot1/cmd_vel", lambda s: twists.append(s.payload.to_bytes()))
    try:
        keys = {"robot1/odom": odometry(0.0, 0.0, 3.0), "robot1/goal_pose": None, "robot1/points": xyz_cloud(WALL, 3.0)}
        keys["robot1/goal_pose"] = PoseStamped(header=header("odom", 3.0), pose=Pose(position=Point(x=8.0, y=0.5), orientation=Quaternion(w=1.0)))
        publishers = {key: robot.declare_publisher(key) for key in keys}
        wait_until(lambda: all(p.matching_status.matching for p in publishers.values()), "the bridge's subscribers")
        for key, msg in keys.items():
            publishers[key].put(serialize_message(msg))
        wait_until(lambda: all(inbox.received for inbox in bridge._inputs.values() if inbox is not bridge._inputs.get("enemies")), "the samples")
        command = bridge.step()
        assert command.state == "track" and command.v > 0
        np.testing.assert_allclose(bridge.planner.goal, [8.0, 0.5])
        assert len(bridge.planner.obstacles) == 1
        assert not [k for k, v in bridge.stats.items() if v and k.startswith("dropped")]
        wait_until(lambda: twists, "the twist on robot1/cmd_vel")
        heard = deserialize_message(twists[-1], Twist)  # what the robot's base controller would read
        assert (heard.linear.x, heard.angular.z) == (command.v, command.omega)
    finally:
        watcher.undeclare()
        bridge.close()
        session.close()
        robot.close()
