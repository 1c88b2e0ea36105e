"""Loading rclpy for the rclpy transport and the simulated ROS 2 robot, from the ``ros2`` extra or a sourced ROS 2.

The extra's wheels (``ros-rclpy``, ``ros-rmw-fastrtps-cpp``, the message packages) put their C++ libraries in
``<prefix>/lib`` and ``site-packages/ros_*.libs``, where the dynamic loader looks only through
``LD_LIBRARY_PATH``, which it reads once, at process start. The wheels' ``ros_wheels_bootstrapper`` handles that
with a ``.pth`` hook that re-executes every Python process of the environment with the variable set: enough
in a plain virtualenv, but it only looks under ``sys.prefix/lib/pythonX.Y/site-packages``, so it misses
``pip install --user``, Debian's ``dist-packages``, wheels in a virtualenv's system site-packages, ``python -S``
and a process that inherited its done-flag from another environment. :func:`import_rclpy` with ``reexec``
(the command-line entry points) covers those: when rclpy's C extension cannot load a library, it finds the
wheels' library folders from their installed file lists and re-executes the command once with them on
``LD_LIBRARY_PATH``. Nothing else needs setting: Fast DDS is the default RMW (``RMW_IMPLEMENTATION`` unset),
and the wheels need no ``AMENT_PREFIX_PATH``. A sourced ROS 2 (``source /opt/ros/<distro>/setup.bash``)
imports as it is.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys
from pathlib import Path
from types import ModuleType

INSTALL_HINT = "pip install -e '.[ros2]' (or source a ROS 2 installation)"
MESSAGE_PACKAGES = ("std_msgs", "sensor_msgs", "geometry_msgs", "nav_msgs")
_REEXECUTED = "HAVEN_ROS2_LIBRARY_PATH_SET"  # set on the re-executed process: never loop


class Ros2Unavailable(RuntimeError):
    """rclpy or a message package cannot be imported; the message is one line with the remedy."""


def wheel_library_dirs() -> list[str]:
    """Folders holding the shared libraries (``lib*.so*``) of the installed ``ros-*`` wheels, wherever pip put them."""
    dirs: set[str] = set()
    for dist in importlib.metadata.distributions():
        if not (dist.metadata["Name"] or "").lower().startswith("ros-"):
            continue
        for file in dist.files or ():
            if file.name.startswith("lib") and ".so" in file.name:
                dirs.add(str(Path(file.locate()).parent.resolve()))
    return sorted(dirs)


def import_rclpy(reexec: bool = False) -> ModuleType:
    """rclpy, with the message packages the bridge uses importable; else :class:`Ros2Unavailable`.

    With ``reexec``, a library that the loader cannot find makes this process re-execute itself (same
    interpreter and arguments) with the wheels' library folders on ``LD_LIBRARY_PATH``; only entry points that
    own the process may ask for that.
    """
    try:
        rclpy = importlib.import_module("rclpy")
        for package in MESSAGE_PACKAGES:
            importlib.import_module(f"{package}.msg")
        return rclpy
    except ModuleNotFoundError as exc:
        raise Ros2Unavailable(f"the rclpy transport needs ROS 2's Python packages ({exc}): {INSTALL_HINT}") from None
    except ImportError as exc:
        reason = str(exc).splitlines()[0]
        current = [p for p in os.environ.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
        missing = [d for d in wheel_library_dirs() if d not in current]
        if reexec and missing and not os.environ.get(_REEXECUTED):
            env = dict(os.environ, LD_LIBRARY_PATH=os.pathsep.join(missing + current), **{_REEXECUTED: "1"})
            sys.stdout.flush()
            sys.stderr.flush()
            os.execve(sys.executable, sys.orig_argv, env)
        where = f"{len(missing)} folders such as {missing[0]}" if missing else "none of the ros-* wheels' folders is missing"
        raise Ros2Unavailable(
            f"rclpy is installed but does not load ({reason}); LD_LIBRARY_PATH needs the ros2 extra's library "
            f"folders ({where})"
        ) from None
