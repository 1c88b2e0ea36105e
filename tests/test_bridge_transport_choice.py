"""Choosing the bridge's transport: Zenoh (the default) never needs ROS; --transport rclpy without rclpy says
so in one line. Runs with or without the ros2 extra (rclpy is hidden from the interpreter where it matters)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from actors.bridge.config import BridgeConfig
from actors.bridge.ros2_config import Ros2Config
from common.config import parse_cli

ROOT = Path(__file__).resolve().parents[1]


def python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)


def test_zenoh_transport_and_the_configs_import_no_ros() -> None:
    done = python(
        "import sys\n"
        "import actors.bridge.__main__, actors.bridge.sim_robot, actors.bridge.zenoh_io, actors.bridge.ros2_config\n"
        "from actors.bridge.__main__ import BridgeApp\n"
        "BridgeApp()\n"
        "ros = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'sensor_msgs', 'nav_msgs', 'geometry_msgs'))\n"
        "print(ros)\n"
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_rclpy_transport_without_rclpy_is_one_clear_line() -> None:
    done = python(
        "import sys\n"
        "sys.modules['rclpy'] = None  # as on a machine without the ros2 extra\n"
        "from actors.bridge.__main__ import main\n"
        "sys.exit(main(['--transport', 'rclpy', '--bridge.selector', 'goal']))\n"
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: the rclpy transport needs ROS 2's Python packages")
    assert "pip install -e '.[ros2]'" in lines[0]


def test_ros2_robot_without_rclpy_is_one_clear_line() -> None:
    done = python(
        "import runpy, sys\n"
        "sys.modules['rclpy'] = None\n"
        "runpy.run_module('actors.bridge.ros2_robot', run_name='__main__')\n"
    )
    assert done.returncode == 1 and done.stderr.strip().startswith("error: the rclpy transport needs ROS 2's")
    assert len(done.stderr.strip().splitlines()) == 1


def test_transport_and_ros2_settings_come_from_the_command_line_and_toml(tmp_path) -> None:
    from actors.bridge.__main__ import BridgeApp

    toml = tmp_path / "bridge.toml"
    toml.write_text('transport = "rclpy"\n[bridge]\nworld_frame = "odom"\n[bridge.ros2]\nnamespace = "robot1"\n'
                    'enemies_topic = "guards"\nsensor_reliability = "reliable"\n')  # fmt: skip
    app = parse_cli(BridgeApp, ["--config", str(toml), "--bridge.ros2.domain-id", "42", "--bridge.cloud-frame", "velodyne"], "")
    assert app.transport == "rclpy" and app.bridge.world_frame == "odom" and app.bridge.cloud_frame == "velodyne"
    assert app.bridge.ros2 == Ros2Config(namespace="robot1", enemies_topic="guards", sensor_reliability="reliable", domain_id=42)
    assert parse_cli(BridgeApp, [], "").transport == "zenoh"
    for bad in (["--bridge.ros2.sensor-reliability", "sometimes"], ["--bridge.ros2.domain-id", "300"]):
        with pytest.raises(SystemExit) as exit_info:  # refused with its reason, before anything runs
            parse_cli(BridgeApp, bad, "")
        assert exit_info.value.code == 2
    assert BridgeConfig().ros2 == Ros2Config()


def test_an_unknown_transport_is_refused() -> None:
    from actors.bridge.__main__ import main

    assert main(["--transport", "carrier-pigeon"]) == 2


def test_rclpy_from_the_wheels_loads_without_their_bootstrap() -> None:
    """As after `pip install --user` or on a Debian Python, where the wheels' own .pth hook does not set
    LD_LIBRARY_PATH: the entry points find the wheels' libraries and restart once with them."""
    pytest.importorskip("rclpy", exc_type=ModuleNotFoundError)
    from actors.bridge.ros2_runtime import wheel_library_dirs

    if not wheel_library_dirs():
        pytest.skip("rclpy comes from a sourced ROS 2, not from the ros2 extra's wheels")
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    env.update(PYTHONPATH=str(ROOT), _ROS_WHEELS_BOOTSTRAP_COMPLETE="1")  # the wheels' hook thinks it ran
    code = (
        "import os\n"
        "from actors.bridge.ros2_runtime import import_rclpy\n"
        "rclpy = import_rclpy(reexec=True)\n"
        "from rclpy.serialization import serialize_message\n"
        "from geometry_msgs.msg import Twist\n"
        "print(len(serialize_message(Twist())), os.environ['HAVEN_ROS2_LIBRARY_PATH_SET'])\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["52", "1"]
    plain = subprocess.run([sys.executable, "-c", code.replace("reexec=True", "reexec=False")], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert plain.returncode != 0 and "LD_LIBRARY_PATH needs the ros2 extra's library folders" in plain.stderr
