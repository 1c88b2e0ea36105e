"""The bridge on a Zenoh session (:class:`Bridge`): subscribers that only store the newest bytes, one control
period at a time (decode, plan with :class:`actors.bridge.planner.BridgePlanner`, publish the Twist CDR on
cmd_vel), the stale-input watchdog, progress log lines and a status message.

Safety: the twist is zero whenever the cloud or the odometry is older than ``stale_timeout`` (wall clock, by
arrival time, so robot and bridge clocks need not agree), and on stop (besides the planner's own zero commands
during warm-up and at the goal). Stale data never drives: a cloud with no finite point, a message in another
frame than ``world_frame`` / ``cloud_frame`` and an odometry older than the newest one are dropped, so they
refresh nothing.

The I/O is in five methods (``_open``, ``_send_twist``, ``_send_status``, ``_decode_enemies``, ``_close_io``);
:class:`actors.bridge.ros2_transport.Ros2Bridge` replaces them to run the same loop as a ROS 2 node.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from typing import Any

import msgpack
import numpy as np
import zenoh

from actors.bridge import ros_msgs
from actors.bridge.config import BridgeConfig
from actors.bridge.enemies import EnemyReport, decode_enemies, enemy_defaults
from actors.bridge.planner import BridgePlanner, Command, Selector, compose, enemies_in_map, odometry_in_map
from common.wire import PROTOCOL_VERSION, WireError

log = logging.getLogger(__name__)


class _Latest:
    """The newest payload of one input and its arrival time; written by a transport callback, taken by the loop."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._item: tuple[bytes, float] | None = None
        self.received = 0
        self.overwritten = 0

    def put(self, payload: bytes) -> None:
        with self._lock:
            self.received += 1
            self.overwritten += self._item is not None
            self._item = (payload, time.monotonic())

    def take(self) -> tuple[bytes, float] | None:
        with self._lock:
            item, self._item = self._item, None
            return item


class Bridge:
    """The bridge on a Zenoh session: subscribe, run control periods, publish twists (see the module doc).

    ``stats`` counts: periods, decisions, stale_periods, warmup_periods, clouds, odoms, goals, enemy_messages,
    clouds_skipped (a newer cloud arrived before the loop took the previous one), cloud_without_odom,
    sync_timeouts (no odometry of the cloud's stamp within sync_timeout),
    perception_errors (PolyGen or the persistence filter raised; the previous obstacles are kept),
    dropped_cloud, dropped_odom, dropped_goal, dropped_enemies and by cause: dropped_cloud_empty (no finite
    point), dropped_<input>_frame (not in world_frame / cloud_frame), dropped_odom_out_of_order (stamped before
    the newest odometry, unless the inputs had gone stale: a restarted robot), dropped_enemies_<reason> (the
    :data:`common.wire.REASONS` tag of a msgpack message), enemies_widened, enemies_expired, invalid_choices,
    overruns (timer periods that started late by more than a period).
    """

    def __init__(self, cfg: BridgeConfig, session: zenoh.Session, selector: Selector | None = None):
        self.cfg = cfg
        self.planner = BridgePlanner(cfg, selector)
        self.stats: Counter[str] = Counter()
        self._cloud_event = threading.Event()
        self._arrival = threading.Event()  # any other input arrived (wakes the cloud/odometry sync)
        self.pose: ros_msgs.OdometryPose | None = None
        """Newest robot pose and velocity, map frame."""
        self.pose_stamp: float | None = None
        """header.stamp (s) of that odometry."""
        self.enemies: EnemyReport | None = None
        self.last_command = Command(0.0, 0.0, "stale")
        self.loop_ms = 0.0
        self.cloud_stamp: float | None = None
        """header.stamp (s) of the newest cloud received."""
        self._pose_rx = self._cloud_rx = self._enemies_rx = -math.inf
        self._stale = True
        self._next_progress = time.monotonic() + cfg.progress_seconds
        self._closed = False
        self._open(session)

    # -- transport (Zenoh here; a subclass replaces these five) ----------------------------------------------
    def _open(self, session: zenoh.Session) -> None:
        """Fill ``_inputs`` (one :class:`_Latest` per input in use) and declare what feeds them
        (:meth:`_receive`) and what :meth:`_send_twist` and :meth:`_send_status` publish on."""
        self.session = session
        self.keys = self.cfg.keys()
        self._inputs = {name: _Latest() for name in ("cloud", "odom", "goal", "enemies") if self.keys[name]}
        self._subscribers = [
            session.declare_subscriber(self.keys[name], self._callback(name)) for name in self._inputs
        ]
        self._cmd = session.declare_publisher(
            self.keys["cmd_vel"],
            congestion_control=zenoh.CongestionControl.BLOCK,  # a zero twist must never be dropped
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )
        # In lockstep the status is the acknowledgement a simulator waits for: it must not be dropped.
        status_congestion = zenoh.CongestionControl.BLOCK if self.cfg.trigger == "cloud" else zenoh.CongestionControl.DROP
        self._status = (
            session.declare_publisher(self.keys["status"], congestion_control=status_congestion)
            if self.keys["status"]
            else None
        )

    def _callback(self, name: str):
        def on_sample(sample: zenoh.Sample) -> None:
            self._receive(name, sample.payload.to_bytes())

        return on_sample

    def _send_twist(self, cdr: bytes) -> None:
        self._cmd.put(cdr)

    def _send_status(self, status: dict[str, Any]) -> None:
        self._status.put(msgpack.packb(status, use_bin_type=True))

    def _decode_enemies(self, raw: bytes) -> EnemyReport:
        return decode_enemies(raw, **enemy_defaults(self.cfg))

    def _close_io(self) -> None:
        for entity in [*self._subscribers, self._cmd, *([self._status] if self._status else [])]:
            entity.undeclare()

    def _receive(self, name: str, payload: bytes) -> None:
        """A transport callback: store the newest ``payload`` of input ``name`` and wake the loop."""
        self._inputs[name].put(payload)
        (self._cloud_event if name == "cloud" else self._arrival).set()

    # -- one control period ------------------------------------------------------------------------
    def step(self) -> Command:
        """One control period: take the newest inputs, update perception, publish and return the command."""
        start = time.perf_counter()
        cloud = self._take_cloud()
        if cloud is not None and self.cfg.sync_timeout > 0:
            self._await_inputs_at(cloud[1])
        else:
            self._take_inputs()
        if cloud is not None:
            self._perceive(*cloud)
        now = time.monotonic()
        stale = now - self._pose_rx > self.cfg.stale_timeout or now - self._cloud_rx > self.cfg.stale_timeout
        if stale != self._stale:
            if stale:
                log.warning("bridge: cloud or odometry older than %.2f s: zero twist until they return", self.cfg.stale_timeout)
            else:
                log.info("bridge: cloud and odometry fresh: driving")
            self._stale = stale
        if stale:
            command = Command(0.0, 0.0, "stale")
        else:
            before = self.planner.decision_count
            command = self.planner.act(self.pose, self.enemies)
            self.stats["decisions"] += self.planner.decision_count - before
        self.stats["periods"] += 1
        self.stats[f"{command.state}_periods"] += 1
        self.stats["invalid_choices"] = self.planner.invalid_choices
        self.stats["clouds_skipped"] = self._inputs["cloud"].overwritten
        if command.state == "arrived" and self.last_command.state != "arrived":
            log.info("bridge: arrived at the goal (%.2f, %.2f)", *self.planner.goal)
        self._publish(command)
        self.loop_ms = 1e3 * (time.perf_counter() - start)
        self._publish_status(command, stale)
        self._progress()
        return command

    def watchdog(self) -> bool:
        """Between clouds (trigger 'cloud'): publish a zero twist if the inputs went stale. True if it did."""
        self._take_inputs()
        now = time.monotonic()
        if now - self._pose_rx <= self.cfg.stale_timeout and now - self._cloud_rx <= self.cfg.stale_timeout:
            return False
        if not self._stale:
            log.warning("bridge: no cloud or odometry for %.2f s: zero twist", self.cfg.stale_timeout)
            self._stale = True
        self.stats["stale_periods"] += 1
        self._publish(Command(0.0, 0.0, "stale"))
        self._progress()
        return True

    def _take_inputs(self) -> None:
        self._take_goal()
        self._take_odometry()
        self._take_enemies()

    def _await_inputs_at(self, stamp: float) -> None:
        """Take inputs until the odometry (and a stamped enemies message) reach ``stamp``, or sync_timeout."""
        deadline = time.monotonic() + self.cfg.sync_timeout
        while True:
            self._arrival.clear()  # before taking: an arrival after the take still wakes the wait below
            self._take_inputs()
            pose_ok = self.pose_stamp is not None and self.pose_stamp >= stamp - 1e-6
            enemies_ok = self.enemies is None or self.enemies.stamp is None or self.enemies.stamp >= stamp - 1e-6
            if pose_ok and enemies_ok:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.stats["sync_timeouts"] += 1
                if self.stats["sync_timeouts"] == 1:
                    log.warning(
                        "bridge: no odometry%s stamped at or after the cloud (%.3f s) within %.2f s; using the newest "
                        "(are the clocks of the cloud and odometry stamps the same?)",
                        "" if enemies_ok else " or enemies", stamp, self.cfg.sync_timeout,
                    )  # fmt: skip
                return
            self._arrival.wait(remaining)

    def _take_goal(self) -> None:
        item = self._inputs["goal"].take() if "goal" in self._inputs else None
        if item is None:
            return
        try:
            goal = ros_msgs.decode_pose_stamped(item[0])
            self._check_frame("goal", goal.frame_id, self.cfg.world_frame)
        except ValueError as exc:
            self.stats["dropped_goal"] += 1
            log.warning("bridge: dropped a goal message: %s", exc)
            return
        self.stats["goals"] += 1
        x, y, _ = compose(self.cfg.odom_to_map, (goal.x, goal.y, 0.0))
        if self.planner.set_goal((x, y)):
            log.info("bridge: new goal (%.2f, %.2f)", x, y)

    def _take_odometry(self) -> None:
        item = self._inputs["odom"].take()
        if item is None:
            return
        try:
            msg = ros_msgs.decode_odometry(item[0])
            pose = ros_msgs.odometry_pose(msg)
            self._check_frame("odom", msg.header.frame_id, self.cfg.world_frame)
            stamp = ros_msgs.stamp_seconds(msg)
            # Older than the newest: delivered out of order, it would move the robot back. After a stale gap the
            # stamps may restart (a rebooted robot or simulator), so then any stamp is taken.
            if self.pose_stamp is not None and stamp < self.pose_stamp and item[1] - self._pose_rx <= self.cfg.stale_timeout:
                self.stats["dropped_odom_out_of_order"] += 1
                raise ValueError(f"stamped {stamp:.3f} s, before the newest odometry ({self.pose_stamp:.3f} s)")
        except ValueError as exc:
            self.stats["dropped_odom"] += 1
            log.warning("bridge: dropped an odometry message: %s", exc)
            return
        self.stats["odoms"] += 1
        self.pose = odometry_in_map(pose, self.cfg.odom_to_map)
        self.pose_stamp = stamp
        self._pose_rx = item[1]

    def _take_enemies(self) -> None:
        cfg = self.cfg
        item = self._inputs["enemies"].take() if "enemies" in self._inputs else None
        if item is not None:
            try:
                report = enemies_in_map(self._decode_enemies(item[0]), cfg.odom_to_map)
            except (WireError, ValueError) as exc:  # ValueError: a ROS message that does not decode, or its frame
                self.stats["dropped_enemies"] += 1
                if isinstance(exc, WireError):
                    self.stats[f"dropped_enemies_{exc.reason}"] += 1
                log.warning("bridge: dropped an enemies message: %s", exc)
            else:
                self.stats["enemy_messages"] += 1
                self.stats["enemies_widened"] += report.widened
                self.enemies, self._enemies_rx = report, item[1]
        if self.enemies is not None and time.monotonic() - self._enemies_rx > cfg.enemies_timeout:
            self.stats["enemies_expired"] += 1
            log.warning("bridge: no enemies message for %.2f s: planning without enemies", cfg.enemies_timeout)
            self.enemies = None

    def _take_cloud(self) -> tuple[np.ndarray, float, float] | None:
        """The newest cloud decoded: (robot-frame points, header stamp, arrival time), or None."""
        item = self._inputs["cloud"].take()
        if item is None:
            return None
        try:
            cloud = ros_msgs.decode_pointcloud2(item[0])
            self._check_frame("cloud", cloud.header.frame_id, self.cfg.cloud_frame)
            points = ros_msgs.pointcloud_xyz(cloud)
            if not len(points):  # a blind sensor: an empty map would let the robot drive into what it saw before
                self.stats["dropped_cloud_empty"] += 1
                raise ValueError(f"no finite point among its {int(cloud.width) * int(cloud.height)}")
        except ValueError as exc:
            self.stats["dropped_cloud"] += 1
            log.warning("bridge: dropped a point cloud: %s", exc)
            return None
        self.cloud_stamp = ros_msgs.stamp_seconds(cloud)
        return points, self.cloud_stamp, item[1]

    def _perceive(self, points: np.ndarray, stamp: float, received: float) -> None:
        if self.pose is None:
            self.stats["cloud_without_odom"] += 1
            return
        try:
            self.planner.perceive(points, (self.pose.x, self.pose.y, self.pose.yaw), self.enemies)
        except Exception:  # a perception bug on an odd cloud must not kill the loop: keep the last map
            self.stats["perception_errors"] += 1
            log.exception("bridge: perception failed on a cloud; keeping the previous obstacles")
            return
        self.stats["clouds"] += 1
        self._cloud_rx = received

    # -- output ------------------------------------------------------------------------------------------
    def _check_frame(self, name: str, frame_id: str, expected: str) -> None:
        """ValueError (and dropped_<name>_frame counted) when ``expected`` is set and ``frame_id`` differs."""
        if expected and frame_id != expected:
            self.stats[f"dropped_{name}_frame"] += 1
            raise ValueError(f"in frame {frame_id!r}, expected {expected!r}")

    def _publish(self, command: Command) -> None:
        self._send_twist(ros_msgs.twist_cdr(command.v, command.omega))
        self.last_command = command

    def _publish_status(self, command: Command, stale: bool) -> None:
        if self._status is None:
            return
        planner, pose, decision = self.planner, self.pose, self.planner.decision
        status = {
            "v": PROTOCOL_VERSION,
            "period": self.stats["periods"],
            "state": command.state,
            "stale": stale,
            "cloud_stamp": self.cloud_stamp,
            "pose": None if pose is None else [pose.x, pose.y, pose.yaw],
            "goal": None if planner.goal is None else planner.goal.tolist(),
            "subgoal": None if decision is None else decision.target.tolist(),
            "subgoal_index": None if decision is None else decision.index,
            "decisions": planner.decision_count,
            "cmd": [command.v, command.omega],
            "obstacles": [polygon.tolist() for polygon in planner.obstacles.polygons],
            "enemies": 0 if self.enemies is None else self.enemies.state.count,
            "loop_ms": self.loop_ms,
        }
        self._send_status(status)

    def _progress(self) -> None:
        if self.cfg.progress_seconds <= 0 or time.monotonic() < self._next_progress:
            return
        self._next_progress = time.monotonic() + self.cfg.progress_seconds
        s, pose, planner = self.stats, self.pose, self.planner
        where = "no odometry yet" if pose is None else f"pose ({pose.x:.2f}, {pose.y:.2f}, {math.degrees(pose.yaw):.0f} deg)"
        to_goal = "" if pose is None or planner.goal is None else f", {math.dist((pose.x, pose.y), planner.goal):.1f} m to goal"
        sub = planner.decision
        subgoal = "none" if sub is None else f"{sub.index} at ({sub.target[0]:.1f}, {sub.target[1]:.1f})"
        dropped = {k: v for k, v in s.items() if k.startswith("dropped") and v}
        log.info(
            "bridge: %d periods (%d stale), %d decisions | %s%s | %d obstacles, subgoal %s | cmd %s v %.2f omega %.2f"
            " | loop %.1f ms | dropped %s",
            s["periods"], s["stale_periods"], planner.decision_count, where, to_goal, len(planner.obstacles), subgoal,
            self.last_command.state, self.last_command.v, self.last_command.omega, self.loop_ms, dropped or "none",
        )  # fmt: skip

    # -- running --------------------------------------------------------------------------------------------
    def run(self, stop: threading.Event | None = None, max_periods: int = 0) -> Counter[str]:
        """Run control periods until ``stop`` is set (or ``max_periods`` > 0 were run); then stop the robot.

        Returns ``stats``. With trigger 'timer' a period starts every ``period`` s; with 'cloud' one starts
        per received cloud, and the watchdog zeroes the twist when no cloud arrives in time.
        """
        stop = stop if stop is not None else threading.Event()
        period = self.cfg.period
        next_tick = time.monotonic()
        try:
            while not stop.is_set() and not (max_periods and self.stats["periods"] >= max_periods):
                if self.cfg.trigger == "cloud":
                    if self._cloud_event.wait(timeout=period):
                        self._cloud_event.clear()
                        self.step()
                    else:
                        self.watchdog()
                    continue
                next_tick += period
                delay = next_tick - time.monotonic()
                if delay < -period:  # far behind (a slow period): skip the missed ticks rather than burst
                    self.stats["overruns"] += 1
                    next_tick = time.monotonic()
                elif delay > 0 and stop.wait(delay):
                    break
                self.step()
        finally:
            self.halt()
        return self.stats

    def halt(self) -> None:
        """Publish a zero twist (the robot stops)."""
        self._publish(Command(0.0, 0.0, "stopped"))

    def close(self) -> None:
        """Stop the robot and undeclare every subscriber and publisher (the session stays open)."""
        if self._closed:
            return
        self._closed = True
        self.halt()
        self._close_io()
