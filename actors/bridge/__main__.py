"""`python -m actors.bridge` (and `python -m actors --bridge ros2 ...`): the 3D-transfer bridge.

Connects to a robot's (or a Unity scene's) zenoh-bridge-ros2dds at --endpoint and drives it: PointCloud2 +
Odometry in, Twist out (see actors/bridge/ and docs/3d-transfer.md). With --sim the simulated robot
of actors/bridge/sim_robot.py runs in this process too, listening on --endpoint, so one command shows the
whole loop. Ctrl-C or SIGTERM stops the robot (zero twist) and exits.

With --transport rclpy the bridge is a native ROS 2 node on the robot's DDS network instead
(actors/bridge/ros2_transport.py; needs the ros2 extra), and --sim runs the simulated robot as a second ROS 2
node (actors/bridge/ros2_robot.py).
"""

from __future__ import annotations

import dataclasses
import logging
import sys

from actors.bridge.config import BridgeConfig
from actors.bridge.lifecycle import serve
from actors.bridge.planner import make_selector
from actors.bridge.ros2_runtime import Ros2Unavailable, import_rclpy
from actors.bridge.zenoh_io import Bridge
from actors.bridge.sim_robot import SimRobotConfig, open_robot_session, run_sim_robot, sim_for_bridge
from actors.policies import act_single_threaded
from common.config import ZenohConfig

log = logging.getLogger("actors.bridge")

TRANSPORTS = ("zenoh", "rclpy")


@dataclasses.dataclass
class BridgeApp:
    """`python -m actors --bridge ros2`: drive a ROS 2 robot or Unity scene with the HAVEN policy, over Zenoh
    or as a ROS 2 node."""

    bridge: BridgeConfig = dataclasses.field(default_factory=BridgeConfig)
    """The bridge (key names, timing, perception, limits, selector)."""
    transport: str = "zenoh"
    """'zenoh': through zenoh-bridge-ros2dds (or a Zenoh scene) at zenoh.endpoint, no ROS needed on this side;
    'rclpy': a native ROS 2 node on the robot's DDS network (pip install -e '.[ros2]' or a sourced ROS 2;
    settings in --bridge.ros2.*)."""
    zenoh: ZenohConfig = dataclasses.field(default_factory=lambda: ZenohConfig(endpoint="tcp/127.0.0.1:7447"))
    """Zenoh session; the bridge connects to zenoh.endpoint (zenoh-bridge-ros2dds listens on 7447 by default)."""
    sim: bool = False
    """Also run the simulated robot in this process (it listens on zenoh.endpoint, or is a second ROS 2 node with
    --transport rclpy, and uses the bridge's keys or topics)."""
    robot: SimRobotConfig = dataclasses.field(default_factory=SimRobotConfig)
    """The simulated robot of --sim (its key names are taken from --bridge.*)."""
    max_periods: int = 0
    """Stop after this many control periods; 0 = until Ctrl-C (or, with --sim, the end of the episode)."""


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (without the program name), run the bridge, return the exit code."""
    from common.config import ConfigError, parse_cli
    from common.zenoh_session import ZenohSessionError, open_session

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        app = parse_cli(BridgeApp, sys.argv[1:] if argv is None else argv, __doc__)
        if app.sim and app.robot.lockstep and app.bridge.trigger != "cloud":
            raise ValueError("--robot.lockstep needs --bridge.trigger cloud (the bridge must answer every cloud)")
        if app.transport not in TRANSPORTS:
            raise ValueError(f"--transport must be one of {TRANSPORTS}, got {app.transport!r}")
        if app.transport == "rclpy":
            import_rclpy(reexec=True)  # before any work: it may restart this process with the wheels' libraries
        selector = make_selector(app.bridge)  # a bad checkpoint fails here, before any session opens
        act_single_threaded()
        if app.transport == "rclpy":
            from actors.bridge.ros2_app import run as run_rclpy
        else:
            robot_session = open_robot_session(app.zenoh) if app.sim else None
            session = open_session(app.zenoh, "bridge")
            bridge = Bridge(app.bridge, session, selector)
    except (ConfigError, ValueError, ZenohSessionError, Ros2Unavailable) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if app.transport == "rclpy":
        return run_rclpy(app, selector)
    keys = ", ".join(f"{name} {key!r}" for name, key in bridge.keys.items() if key)
    log.info("bridge: %s selector via %s; keys: %s", app.bridge.selector, app.zenoh.endpoint, keys)
    robot = None
    if robot_session is not None:
        robot_cfg = sim_for_bridge(app.robot, app.bridge)
        robot = lambda stop: run_sim_robot(robot_cfg, robot_session, stop)  # noqa: E731

    def close() -> None:
        for s in (session, robot_session):
            if s is not None:
                s.close()

    return serve(bridge, app.max_periods, robot, close, log)


if __name__ == "__main__":
    sys.exit(main())
