"""The 3D-transfer bridge (SPEC section 6, paper section VI-B): ROS 2 sensor messages in, a Twist out.

One control period, on a robot or a Unity scene reached through ``zenoh-bridge-ros2dds``:

    PointCloud2 + Odometry (CDR)  ->  robot-frame points, map-frame pose
      -> PolyGen -> persistence filter -> Obstacles (convex polygons, map frame)
      -> at a decision: candidates + features + k-step history, exactly as in 2D (common.candidates,
         common.features), in the pipeline the checkpoint records (common.pipeline)
         -> selector: the 2D DTQN weights ('dtqn') or always the goal ('goal') -> subgoal
      -> the 2D tracker, unchanged (HidingTracker.steer, or PotentialFieldController.force in the paper
         configuration) -> force_to_twist -> Twist CDR on cmd_vel

The modules, by role:

- :mod:`actors.bridge.config`: :class:`BridgeConfig`, every knob (key names, timing, perception, limits,
  selector), and the Zenoh key names.
- :mod:`actors.bridge.enemies`: the enemies message codec (:func:`decode_enemies` / :func:`encode_enemies`).
- :mod:`actors.bridge.planner`: :class:`BridgePlanner`, perception, decisions and control with no I/O (tests
  and bench/bridge.py call it), and the selector.
- :mod:`actors.bridge.zenoh_io`: :class:`Bridge`, the Zenoh side (subscribers, control periods, the
  stale-input watchdog, progress log lines, the status message).
- :mod:`actors.bridge.ros_msgs`, :mod:`actors.bridge.command`, :mod:`actors.bridge.polygen`: ROS 2 CDR
  messages, twist conversion, point cloud -> polygons. :mod:`actors.bridge.sim_robot`: a simulated robot.

The public names of those four modules can also be imported from ``actors.bridge`` itself (loaded on first
use, so importing one submodule does not import the others).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "config": ("BridgeConfig", "SELECTORS", "TRIGGERS", "ros_topic_key", "validate_key"),
    "enemies": ("ENEMIES_MAX_BYTES", "EnemyReport", "decode_enemies", "encode_enemies", "enemy_defaults", "no_enemies"),
    "planner": ("BridgePlanner", "Command", "Decision", "Selector", "compose", "enemies_in_map", "make_selector",
                "odometry_in_map", "planner_pipeline"),  # fmt: skip
    "zenoh_io": ("Bridge",),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{module}"), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
