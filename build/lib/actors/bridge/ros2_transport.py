"""The bridge as a native ROS 2 node (``--transport rclpy``): rclpy subscriptions and publishers on the robot's
own DDS network, in place of Zenoh and zenoh-bridge-ros2dds.

The control loop is :class:`actors.bridge.zenoh_io.Bridge`'s, unchanged: the newest input of each topic, one
control period at a time (the timer, or one per cloud), pairing by header stamp, the stale-input watchdog
(zero twist), drops counted by cause, progress log lines and the status message. Only the I/O differs:

- The subscriptions are raw (each message arrives as the CDR its publisher serialized), so every input goes
  through the same decoders (:mod:`actors.bridge.ros_msgs`) and drop counters as over Zenoh, and the Twist
  goes out as the same CDR bytes.
- Enemies arrive as ``geometry_msgs/PoseArray`` on ``ros2.enemies_topic``: one pose per enemy, position x, y and
  heading (the orientation's yaw) in the odometry's frame; aperture, FoV range, ring range and speed (along
  the heading) are ``enemy_aperture_deg``, ``enemy_fov_range``, ``enemy_ring_range``, ``enemy_speed``. A
  header stamp of 0 means unstamped (no pairing with the clouds).
- The status is JSON in a ``std_msgs/String`` on ``ros2.status_topic``.
- QoS: inputs best effort (ROS's sensor-data profile), cmd_vel and status reliable; ``ros2.*`` changes them.

Callbacks run on one executor thread (:class:`Ros2Node`); the loop runs on the caller's, as over Zenoh.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String

from actors.bridge import ros_msgs
from actors.bridge.enemies import EnemyReport
from actors.bridge.ros2_config import Ros2Config
from actors.bridge.ros2_runtime import Ros2Unavailable
from actors.bridge.zenoh_io import Bridge, _Latest
from common.geometry import EnemyState
from common.wire import WireError

log = logging.getLogger(__name__)

INPUT_TYPES = {"cloud": PointCloud2, "odom": Odometry, "goal": PoseStamped, "enemies": PoseArray}


def qos(reliability: str, depth: int) -> QoSProfile:
    """A keep-last profile of ``depth`` with ``reliability`` ('best-effort' or 'reliable'), volatile."""
    policy = ReliabilityPolicy.BEST_EFFORT if reliability == "best-effort" else ReliabilityPolicy.RELIABLE
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=policy)


class Ros2Node:
    """A ROS 2 node in its own rclpy context (its own DDS participant), its callbacks spun on a thread.

    rclpy's signal handlers stay off: the bridge's own SIGINT/SIGTERM handling publishes the last zero twist
    before the context shuts down.
    """

    def __init__(self, cfg: Ros2Config):
        self.context = Context()
        domain = {} if cfg.domain_id < 0 else {"domain_id": cfg.domain_id}
        try:
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO, **domain)
        except Exception as exc:  # RCLError and friends: a bad RMW_IMPLEMENTATION, ROS_DOMAIN_ID, ...
            raise Ros2Unavailable(f"ROS 2 did not start: {str(exc).splitlines()[0]}") from None
        self.node = rclpy.create_node(cfg.node_name, namespace=cfg.namespace or None, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"rclpy-{cfg.node_name}", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        """Stop spinning, destroy the node and shut the context down (idempotent)."""
        if not self.context.ok():
            return
        self.executor.shutdown()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        self.context.try_shutdown()


class Ros2Bridge(Bridge):
    """:class:`Bridge` on a ROS 2 node: raw subscriptions feed its inputs, rclpy publishers carry its twist
    and status (see the module doc). ``topics`` maps each input and output to its resolved ROS name. Its
    subscriptions and publishers live as long as the node."""

    def _open(self, node: Any) -> None:
        cfg, ros2 = self.cfg, self.cfg.ros2
        self.node = node
        names = {"cloud": cfg.cloud_topic, "odom": cfg.odom_topic, "goal": cfg.goal_topic, "enemies": ros2.enemies_topic}
        names = {name: topic for name, topic in names.items() if topic}
        self._inputs = {name: _Latest() for name in names}
        sensor_qos = qos(ros2.sensor_reliability, ros2.sensor_depth)
        self._subscriptions = [
            node.create_subscription(INPUT_TYPES[name], topic, self._subscriber(name), sensor_qos, raw=True)
            for name, topic in names.items()
        ]
        command_qos = qos(ros2.command_reliability, ros2.command_depth)
        self._cmd = node.create_publisher(Twist, cfg.cmd_vel_topic, command_qos)
        self._status = node.create_publisher(String, ros2.status_topic, command_qos) if ros2.status_topic else None
        outputs = {"cmd_vel": self._cmd, **({"status": self._status} if self._status else {})}
        self.topics = {name: sub.topic_name for name, sub in zip(names, self._subscriptions)}
        self.topics.update({name: publisher.topic_name for name, publisher in outputs.items()})

    def _subscriber(self, name: str):
        def on_message(raw: bytes) -> None:
            self._receive(name, raw)

        return on_message

    def _send_twist(self, cdr: bytes) -> None:
        self._cmd.publish(cdr)  # serialized already: rclpy publishes the bytes as they are

    def _send_status(self, status: dict[str, Any]) -> None:
        self._status.publish(String(data=json.dumps(status)))

    def _decode_enemies(self, raw: bytes) -> EnemyReport:
        cfg = self.cfg
        poses, frame_id, stamp = ros_msgs.decode_pose_array(raw)
        self._check_frame("enemies", frame_id, cfg.world_frame)
        if len(poses) > cfg.max_enemies:
            raise WireError("range", f"{len(poses)} enemies exceed the limit of {cfg.max_enemies}")
        heading = poses[:, 2]
        aperture = np.full(len(poses), math.radians(cfg.enemy_aperture_deg))
        state = EnemyState(poses[:, :2].copy(), heading.copy(), aperture, cfg.enemy_fov_range, cfg.enemy_ring_range)
        velocity = cfg.enemy_speed * np.column_stack([np.cos(heading), np.sin(heading)])
        return EnemyReport(state, velocity, False, stamp if stamp > 0 else None)

    def _close_io(self) -> None:
        """Wait (up to 1 s) until every reliable subscriber acknowledged the last (zero) twist, so a node closed
        next still stops the robot. The entities stay: rclpy cannot destroy them under a spinning executor
        (InvalidHandle in its thread); they go with the node (:meth:`Ros2Node.close`)."""
        if self.cfg.ros2.command_reliability == "reliable":
            self._cmd.wait_for_all_acked(Duration(seconds=1.0))
