"""Settings of the bridge's rclpy transport (``--transport rclpy``): the ROS 2 node, its DDS domain, the topics
only that transport has, and the QoS of what it subscribes and publishes.

Plain dataclasses with no ROS import, so ``BridgeConfig`` and ``--help`` work where rclpy is not installed.
"""

from __future__ import annotations

import dataclasses

QOS_RELIABILITIES = ("best-effort", "reliable")


@dataclasses.dataclass
class Ros2Config:
    """The rclpy transport: a native ROS 2 node on the robot's DDS network (no zenoh-bridge-ros2dds).

    The cloud, odometry, cmd_vel and goal topic names are the bridge's (``--bridge.cloud-topic``, ...); relative
    names resolve under ``namespace``. Inputs default to best effort, which matches reliable and best-effort
    publishers alike; outputs to reliable, which every subscriber accepts.
    """

    node_name: str = "haven_bridge"
    """Name of the ROS 2 node."""
    namespace: str = ""
    """ROS namespace of the node ('' = the root): relative topic names ('points') resolve under it
    (/robot1/points), absolute ones ('/points') do not."""
    domain_id: int = -1
    """DDS domain (0..232); -1 = ROS_DOMAIN_ID from the environment, else 0. Discovery range and the RMW follow
    the usual ROS 2 variables (ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_LOCALHOST_ONLY, RMW_IMPLEMENTATION)."""
    enemies_topic: str = "enemies"
    """geometry_msgs/PoseArray of the enemies, one pose per enemy: position x, y and heading (the orientation's
    yaw) in the odometry's frame; aperture, ranges and speed come from --bridge.enemy-*. '' = no enemies."""
    status_topic: str = "haven/bridge/status"
    """std_msgs/String where the bridge publishes its status (JSON, the fields of the Zenoh status message)
    after each control period's twist; a lockstep simulator waits on its cloud_stamp. '' = none."""
    sensor_reliability: str = "best-effort"
    """Reliability on the sensor topics (cloud, odometry, goal, enemies: the bridge subscribes, the simulated
    robot publishes): 'best-effort' (ROS's sensor-data profile; a best-effort subscription also hears reliable
    publishers) or 'reliable' (a reliable subscription hears reliable publishers only)."""
    sensor_depth: int = 5
    """History depth (keep last) on the sensor topics; the bridge only uses the newest message."""
    command_reliability: str = "reliable"
    """Reliability on cmd_vel and the status (the bridge publishes, the simulated robot subscribes): 'reliable'
    (a zero twist is resent until delivered; every subscriber accepts it) or 'best-effort' (only best-effort
    subscribers hear it)."""
    command_depth: int = 1
    """History depth (keep last) on cmd_vel and the status: a newer twist supersedes an older one."""

    def __post_init__(self) -> None:
        for name in ("sensor_reliability", "command_reliability"):
            if getattr(self, name) not in QOS_RELIABILITIES:
                raise ValueError(f"ros2 {name} must be one of {QOS_RELIABILITIES}, got {getattr(self, name)!r}")
        if self.sensor_depth < 1 or self.command_depth < 1:
            raise ValueError("ros2 sensor_depth and command_depth must be >= 1")
        if not (self.domain_id == -1 or 0 <= self.domain_id <= 232):
            raise ValueError(f"ros2 domain_id must be -1 (from ROS_DOMAIN_ID) or in 0..232, got {self.domain_id}")
        if not self.node_name:
            raise ValueError("ros2 node_name must not be empty")
