"""The simulated robot of :mod:`actors.bridge.sim_robot` as a native ROS 2 node: the same 2D world, simulated
LiDAR and motion, over DDS.

    python -m actors.bridge.ros2_robot --robot.map-seed 3 [--robot.lockstep]

Every step it publishes ``sensor_msgs/PointCloud2`` on ``cloud_topic`` (organized, Velodyne layout, NaN
no-returns), ``nav_msgs/Odometry`` on ``odom_topic``, the goal as ``geometry_msgs/PoseStamped`` on
``goal_topic`` and the enemies as ``geometry_msgs/PoseArray`` on ``ros2.enemies_topic`` (position and heading;
the rclpy transport's enemies message). It obeys ``geometry_msgs/Twist`` on ``cmd_vel_topic``; at the end it
publishes its metrics as JSON (``std_msgs/String``) on ``result_topic`` and prints them as a JSON line.

The sensor messages hold what the Zenoh robot publishes: rclpy deserializes the CDR that
:meth:`SimRobot.messages` encodes and serializes it again on publish, so an episode sees the same clouds and
odometry over either transport, and the bytes on the wire are rclpy's own. With ``--robot.lockstep`` it waits,
every step, for the bridge's status (``ros2.status_topic``) acknowledging this step's cloud stamp, then for
that twist (the bridge must use ``--bridge.trigger cloud``); otherwise it steps in real time.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
import threading
import time
from typing import Any

from actors.bridge.ros2_runtime import Ros2Unavailable, import_rclpy

try:
    import_rclpy(reexec=__name__ == "__main__")
except Ros2Unavailable as exc:
    if __name__ != "__main__":
        raise
    sys.exit(f"error: {exc}")

from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped, Quaternion, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402
from std_msgs.msg import Header, String  # noqa: E402

from actors.bridge import ros_msgs  # noqa: E402
from actors.bridge.ros2_config import Ros2Config  # noqa: E402
from actors.bridge.ros2_transport import Ros2Node, qos  # noqa: E402
from actors.bridge.sim_robot import Acknowledgements, CommandBox, SimRobot, SimRobotConfig, drive_episode  # noqa: E402

log = logging.getLogger(__name__)

SENSOR_TYPES = {"cloud": PointCloud2, "odom": Odometry, "goal": PoseStamped}


def robot_ros2_config(bridge: Ros2Config) -> Ros2Config:
    """The robot's node settings for a bridge with ``bridge``: same domain, namespace, topics and QoS."""
    return dataclasses.replace(bridge, node_name="haven_sim_robot")


def enemy_pose_array(robot: SimRobot, header: Any) -> PoseArray:
    """The robot's enemies as a PoseArray: one pose per enemy, heading as a yaw quaternion."""
    enemies = robot.world.enemies
    poses = [
        Pose(
            position=Point(x=float(x), y=float(y), z=0.0),
            orientation=Quaternion(z=math.sin(heading / 2), w=math.cos(heading / 2)),
        )
        for (x, y), heading in zip(enemies.pos, enemies.heading)
    ]
    return PoseArray(header=header, poses=poses)


def _json(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:  # not a status we can read: it acknowledges nothing (and must not stop the executor)
        return None


def run_ros2_sim_robot(cfg: SimRobotConfig, ros2: Ros2Config, node: Any, stop: threading.Event | None = None,
                       result_topic: str = "") -> dict[str, Any]:  # fmt: skip
    """One episode on ``node`` (see the module doc); returns :meth:`SimRobot.result` (also published as JSON on
    ``result_topic`` unless it is '').

    Topic names are ``cfg``'s (cloud_topic, ...) and ``ros2.enemies_topic`` / ``ros2.status_topic``. Raises
    TimeoutError when no bridge subscribes to the cloud and odometry within ``connect_timeout``. Its publishers
    and subscriptions stay on ``node`` until the node is closed (rclpy cannot destroy them under a spinning
    executor).
    """
    stop = stop if stop is not None else threading.Event()
    robot = SimRobot(cfg)
    if cfg.lockstep and not ros2.status_topic:
        raise ValueError("lockstep needs the bridge's status topic (its acknowledgements)")
    sensor_qos = qos(ros2.sensor_reliability, ros2.sensor_depth)
    command_qos = qos(ros2.command_reliability, ros2.command_depth)
    topics = {"cloud": cfg.cloud_topic, "odom": cfg.odom_topic, "goal": cfg.goal_topic}
    publishers = {name: node.create_publisher(SENSOR_TYPES[name], topic, sensor_qos) for name, topic in topics.items() if topic}
    enemies = node.create_publisher(PoseArray, ros2.enemies_topic, sensor_qos) if ros2.enemies_topic else None
    result_pub = node.create_publisher(String, result_topic, command_qos) if result_topic else None
    commands, acks = CommandBox(), Acknowledgements()
    node.create_subscription(Twist, cfg.cmd_vel_topic, commands.put, command_qos, raw=True)
    if cfg.lockstep:
        node.create_subscription(String, ros2.status_topic, lambda msg: acks.put(_json(msg.data)), command_qos)

    def publish(messages: dict[str, bytes]) -> None:
        if enemies is not None:
            header = Header(frame_id=cfg.odom_frame)
            header.stamp.sec = int(robot.stamp)
            header.stamp.nanosec = min(round((robot.stamp - int(robot.stamp)) * 1e9), 999_999_999)
            enemies.publish(enemy_pose_array(robot, header))
        for name in ("goal", "odom", "cloud"):  # the cloud last: what it is paired with is on its way already
            if name in publishers:
                publishers[name].publish(deserialize_message(messages[name], SENSOR_TYPES[name]))

    deadline = time.monotonic() + cfg.connect_timeout
    while not (publishers["cloud"].get_subscription_count() and publishers["odom"].get_subscription_count()):
        if time.monotonic() > deadline or stop.wait(0.01):
            raise TimeoutError(f"no bridge subscribed to {publishers['cloud'].topic_name!r} and "
                               f"{publishers['odom'].topic_name!r} within {cfg.connect_timeout} s")  # fmt: skip
    log.info("sim robot (ROS 2): map %d episode %d, a bridge is subscribed; driving", cfg.map_seed, cfg.episode_seed)
    missed = drive_episode(robot, publish, commands, acks, stop)
    result = robot.result(missed)
    result["malformed_commands"] = commands.malformed
    if result_pub is not None:
        result_pub.publish(String(data=json.dumps(result)))
    log.info(
        "sim robot (ROS 2): map %d episode %d done: success %s collision %s steps %d exposure %.2f s (missed %d)",
        cfg.map_seed, cfg.episode_seed, result["success"], result["collision"], result["steps"], result["exposure"],
        missed,
    )  # fmt: skip
    return result



@dataclasses.dataclass
class Ros2RobotApp:
    """`python -m actors.bridge.ros2_robot`: one episode of the simulated robot as a ROS 2 node on DDS."""

    robot: SimRobotConfig = dataclasses.field(default_factory=SimRobotConfig)
    """The simulated robot (world, LiDAR, motion, topic names; its Zenoh key fields are unused here)."""
    ros2: Ros2Config = dataclasses.field(default_factory=lambda: Ros2Config(node_name="haven_sim_robot"))
    """The node: name, namespace, DDS domain, the enemies and status topics, QoS (as the bridge's)."""
    result_topic: str = "haven/sim/result"
    """std_msgs/String topic of the episode's metrics (JSON) at the end; '' = none."""


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m actors.bridge.ros2_robot``; prints the result as one JSON line."""
    from common.config import ConfigError, parse_cli

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        app = parse_cli(Ros2RobotApp, sys.argv[1:] if argv is None else argv, __doc__)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    import signal

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = Ros2Node(app.ros2)
    try:
        result = run_ros2_sim_robot(app.robot, app.ros2, node.node, stop, app.result_topic)
    except TimeoutError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        node.close()
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
