"""`python -m actors --bridge ros2 --transport rclpy`: the bridge node, and with --sim the simulated robot as
a second node, composed (actors/bridge/ros2_transport.py is the bridge node, ros2_robot.py the robot)."""

from __future__ import annotations

import logging
import sys
from typing import Any

from actors.bridge.lifecycle import serve
from actors.bridge.planner import Selector
from actors.bridge.ros2_robot import robot_ros2_config, run_ros2_sim_robot
from actors.bridge.ros2_runtime import Ros2Unavailable
from actors.bridge.ros2_transport import Ros2Bridge, Ros2Node
from actors.bridge.sim_robot import sim_for_bridge

log = logging.getLogger("actors.bridge.ros2_transport")


def run(app: Any, selector: Selector) -> int:
    """``python -m actors --bridge ros2 --transport rclpy``: the bridge node (and, with --sim, the simulated
    robot as a second node, in its own DDS participant) until Ctrl-C, SIGTERM, --max-periods or the episode's end.

    `app` is the command's `actors.bridge.__main__.BridgeApp` (not imported here: that module imports this one)."""
    try:
        bridge_node = Ros2Node(app.bridge.ros2)
    except Ros2Unavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    robot_node = Ros2Node(robot_ros2_config(app.bridge.ros2)) if app.sim else None
    bridge = Ros2Bridge(app.bridge, bridge_node.node, selector)
    topics = ", ".join(f"{name} {topic!r}" for name, topic in bridge.topics.items())
    log.info("bridge: %s selector as ROS 2 node %r; topics: %s", app.bridge.selector, bridge_node.node.get_fully_qualified_name(), topics)
    robot = None
    if robot_node is not None:
        robot_cfg = sim_for_bridge(app.robot, app.bridge)
        robot = lambda stop: run_ros2_sim_robot(robot_cfg, app.bridge.ros2, robot_node.node, stop)  # noqa: E731

    def close() -> None:
        for node in (bridge_node, robot_node):
            if node is not None:
                node.close()

    return serve(bridge, app.max_periods, robot, close, log)
