"""A simulated robot for the bridge: the 2D pymunk world seen through a simulated 3D LiDAR, over Zenoh.

``python -m actors.bridge.sim_robot --map-seed 3`` plays the part of a robot behind ``zenoh-bridge-ros2dds``:
it listens on ``--endpoint``, publishes what a real robot would (CDR ``sensor_msgs/PointCloud2``,
``nav_msgs/Odometry``, a ``geometry_msgs/PoseStamped`` goal) plus the enemies message of
:mod:`actors.bridge.enemies`, and drives by the ``geometry_msgs/Twist`` commands it receives. At the end of the
episode it publishes its metrics (SPEC section 5) on ``result_key``.

The world is ``actors.world.World`` (map seed, episode seed), so enemies, collisions, exposure and every
metric are exactly the 2D ones. What differs is only what the bridge has to work with:

- **LiDAR**: a spinning multi-beam sensor (default 16 beams over -15..+15 deg, 0.5 deg azimuth steps, like a
  VLP-16) mounted ``mount_height`` above the ground at the robot's centre. Each ray is cast in 3D against
  the obstacles extruded to a per-obstacle height (drawn per map), the workspace walls, the enemies (upright
  cylinders) and the ground plane; the first surface hit is returned, so only what the sensor sees is in the
  cloud (occlusion, obstacle tops seen from above, the ground, rays over low obstacles). Range noise is
  Gaussian along the ray, a fraction of returns drops out, and no-returns are NaN in an organized cloud
  (height = beams), with Velodyne's point layout (x, y, z, intensity f4, ring u2, time f4; point_step 22).
- **Motion** (unicycle): the heading integrates the commanded yaw rate (capped at ``omega_max``) exactly,
  and the planar command along the new heading goes to ``World.step``, so the speed cap v_max and the
  pymunk contacts are the 2D ones. ``motion`` decides the forward speed:
  'speed-loop' (default) - a wheeled robot's velocity controller: the speed s tracks the commanded v under
  an acceleration limit ``accel_max`` and the world is stepped with ``u = s (cos yaw, sin yaw)`` and its
  velocity smoothing off (beta = 0: the speed loop is the robot's inertia);
  'smoothed' - ``u = v (cos yaw, sin yaw)`` through the 2D integrator with its smoothing beta unchanged.
  'smoothed' is the 2D agent exactly when the heading follows the force within a step, but it brakes at
  only (1 - beta) of the speed per step and a unicycle cannot push backwards as the 2D force does, so it
  bumps into obstacles the 2D agent turns away from (bench/bridge.py measures both).
- **Odometry** is ground truth in the world frame (odom = map), velocity as the world integrates it.

Timing: ``lockstep`` (tests, benchmarks) publishes a step's messages, waits for the bridge's status message
whose ``cloud_stamp`` is this step's stamp (the bridge publishes it right after the twist that answers the
cloud), steps with that twist, and so on as fast as both sides compute: every command answers exactly the
state it was computed from, so a run is reproducible. The bridge must use trigger 'cloud'. Otherwise the robot steps
every ``period`` s of wall time with the newest twist, like a real one (a twist older than
``command_expiry`` counts as zero, the usual cmd_vel watchdog).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import zenoh

from actors.bridge import ros_msgs
from actors.bridge.command import wrap_angle
from actors.bridge.config import BridgeConfig, ros_topic_key, validate_key
from actors.bridge.enemies import decode_enemies, encode_enemies, enemy_defaults
from actors.bridge.planner import BridgePlanner, Selector, enemies_in_map, odometry_in_map
from actors.bridge.zenoh_io import Bridge
from actors.world import StepResult, World, WorldMap
from common.config import WorldConfig, ZenohConfig
from common.geometry import box_edges, cast_rays
from common.wire import PROTOCOL_VERSION

log = logging.getLogger(__name__)

#: Velodyne's PointCloud2 layout (velodyne_pointcloud): note the unaligned float at offset 18.
VELODYNE_LAYOUT = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4"), ("ring", 16, "u2"), ("time", 18, "f4")]


MOTIONS = ("speed-loop", "smoothed")


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """A spinning multi-beam LiDAR at the robot's centre."""

    beams: int = 16
    """Vertical channels (rows of the organized cloud)."""
    elevation_deg: tuple[float, float] = (-15.0, 15.0)
    """Lowest and highest beam elevation (deg); beams are evenly spaced between them."""
    azimuth_step_deg: float = 0.5
    """Horizontal resolution (deg); 360 / step columns."""
    max_range: float = 12.0
    """Returns farther than this (m, along the ray) are no-returns."""
    min_range: float = 0.1
    """Returns nearer than this (m) are no-returns."""
    mount_height: float = 0.5
    """Height of the optical centre above the ground (m)."""
    range_noise: float = 0.02
    """Standard deviation of the Gaussian range error along the ray (m)."""
    dropout: float = 0.05
    """Probability that a return is lost (NaN)."""

    def __post_init__(self) -> None:
        lo, hi = self.elevation_deg
        if self.beams < 1 or not -90.0 < lo <= hi < 90.0 or not 0.0 < self.azimuth_step_deg <= 90.0:
            raise ValueError(f"LiDAR needs beams >= 1, -90 < elevations < 90 deg and 0 < azimuth step <= 90: {self}")
        if not 0.0 <= self.min_range < self.max_range or self.mount_height <= 0:
            raise ValueError(f"LiDAR needs 0 <= min_range < max_range and mount_height > 0: {self}")
        if self.range_noise < 0 or not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"LiDAR needs range_noise >= 0 and 0 <= dropout < 1: {self}")


@dataclasses.dataclass
class SimRobotConfig:
    """`python -m actors.bridge.sim_robot`: one episode of the 2D world as a ROS 2 robot over Zenoh."""

    map_seed: int = 0
    """Map seed (obstacles and their heights)."""
    episode_seed: int = 0
    """Episode seed (enemies; also the LiDAR noise)."""
    namespace: str = ""
    """ROS namespace its topics appear under on Zenoh (as zenoh-bridge-ros2dds's namespace option does)."""
    cloud_topic: str = "points"
    """PointCloud2 topic it publishes."""
    odom_topic: str = "odom"
    """Odometry topic it publishes."""
    cmd_vel_topic: str = "cmd_vel"
    """Twist topic it obeys."""
    goal_topic: str = "goal_pose"
    """PoseStamped goal topic it publishes every step ('' = none)."""
    enemies_key: str = "haven/enemies"
    """Zenoh key of the enemies message it publishes every step ('' = none)."""
    result_key: str = "haven/sim/result"
    """Zenoh key of the episode metrics message it publishes at the end."""
    status_key: str = "haven/bridge/status"
    """Lockstep: Zenoh key of the bridge's status message, whose cloud_stamp acknowledges a cloud."""
    odom_frame: str = "odom"
    """header.frame_id of the odometry and the goal."""
    base_frame: str = "base_link"
    """child_frame_id of the odometry and header.frame_id of the cloud."""
    lockstep: bool = False
    """Step when the answer to the last messages arrives (needs a bridge with trigger 'cloud'); else real time."""
    period: float = 0.25
    """Real time: wall-clock seconds between steps (each step advances the world by its dt)."""
    command_timeout: float = 5.0
    """Lockstep: longest wait for a twist before stepping with a zero command (counted as missed)."""
    command_expiry: float = 0.5
    """Real time: a twist older than this (s) is ignored and the robot gets a zero command."""
    connect_timeout: float = 20.0
    """How long to wait for a bridge to subscribe to the cloud and odometry, and for its first twist (s)."""
    omega_max: float = 3.0
    """The robot's own yaw-rate limit (rad/s); larger commands saturate."""
    motion: str = "speed-loop"
    """'speed-loop' (a velocity-controlled robot, acceleration-limited) or 'smoothed' (the 2D integrator)."""
    accel_max: float = 2.0
    """'speed-loop': the largest change of forward speed per second (m/s^2), braking and accelerating."""
    start_yaw: float | None = None
    """Initial heading (rad); None = facing the goal."""
    obstacle_height: tuple[float, float] = (0.8, 2.5)
    """Obstacle heights (m) are drawn uniformly from this range, per map."""
    wall_height: float = 1.0
    """Height of the workspace walls (m)."""
    enemy_radius: float = 0.25
    """Enemies appear in the cloud as upright cylinders of this radius (m); 0 = invisible to the LiDAR."""
    enemy_height: float = 1.7
    """Height of the enemy cylinders (m)."""
    lidar: LidarConfig = dataclasses.field(default_factory=LidarConfig)
    """The LiDAR."""
    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)
    """The 2D world (evaluation defaults: 6 obstacles, 5 enemies)."""

    def __post_init__(self) -> None:
        if self.motion not in MOTIONS:
            raise ValueError(f"sim robot motion must be one of {MOTIONS}, got {self.motion!r}")
        if not (self.accel_max > 0 and self.omega_max > 0 and self.period > 0):
            raise ValueError("sim robot accel_max, omega_max and period must be positive")

    def keys(self) -> dict[str, str]:
        """Zenoh keys: cloud, odom, cmd_vel, goal (ROS topics under ``namespace``), enemies, result and status
        (verbatim)."""
        keys = {name: ros_topic_key(self.namespace, getattr(self, f"{name}_topic")) for name in ("cloud", "odom", "cmd_vel", "goal")}
        for name in ("enemies", "result", "status"):
            value = getattr(self, f"{name}_key")
            keys[name] = validate_key(value, f"sim robot {name}_key") if value else ""
        return keys


class SimRobot:
    """The world, the robot's heading and its LiDAR; no I/O (``run_sim_robot`` adds Zenoh).

    ``world_map`` replaces the map ``map_seed`` would generate (e.g. a hand-made scene in a test).
    """

    def __init__(self, cfg: SimRobotConfig, world_map: WorldMap | None = None):
        self.cfg = cfg
        wc = cfg.world
        if cfg.motion == "speed-loop":  # the robot's own speed loop is its inertia; smoothing does not shape draws
            wc = dataclasses.replace(wc, smoothing=0.0)
        self.world = World(wc, cfg.map_seed, cfg.episode_seed, world_map)
        self.speed = 0.0
        start, goal = np.asarray(wc.start, dtype=float), np.asarray(wc.goal, dtype=float)
        self.yaw = wrap_angle(math.atan2(*(goal - start)[::-1]) if cfg.start_yaw is None else cfg.start_yaw)
        self.omega = 0.0
        self.invalid_commands = 0
        # Separate generators: drawing LiDAR noise from the world's would change the enemies' random walk.
        heights = np.random.default_rng([cfg.map_seed, 0x48454947])
        self.heights = heights.uniform(*cfg.obstacle_height, len(self.world.map.obstacles))
        self.noise = np.random.default_rng([cfg.map_seed, cfg.episode_seed, 0x4C494441])
        lidar = cfg.lidar
        self.azimuth = np.deg2rad(np.arange(0.0, 360.0, lidar.azimuth_step_deg)) - math.pi
        self.elevation = np.deg2rad(np.linspace(*lidar.elevation_deg, lidar.beams))
        polygons = self.world.map.obstacles
        self._edges = self.world.obstacle_edges
        self._offsets = np.cumsum([0] + [len(p) for p in polygons[:-1]]).astype(int)
        self._walls = box_edges(wc.bounds)

    # -- sensing ------------------------------------------------------------------------------------------
    def _solid_intervals(self, origin: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Entry and exit distances (A, K) of each ray through each solid (obstacles, enemies, the wall band)
        and the solids' heights (K,); inf entry = the ray misses."""
        d = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (A, 2)
        t_in, t_out, heights = [], [], []
        if len(self._edges):
            a = self._edges[:, 0]
            e = self._edges[:, 1] - a
            ao = a - origin
            denom = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]
            parallel = np.abs(denom) < 1e-12
            safe = np.where(parallel, 1.0, denom)
            t = (ao[None, :, 0] * e[None, :, 1] - ao[None, :, 1] * e[None, :, 0]) / safe
            s = (ao[None, :, 0] * d[:, None, 1] - ao[None, :, 1] * d[:, None, 0]) / safe
            hit = ~parallel & (t > 0) & (s >= 0) & (s <= 1)
            t_in.append(np.minimum.reduceat(np.where(hit, t, np.inf), self._offsets, axis=1))
            t_out.append(np.maximum.reduceat(np.where(hit, t, -np.inf), self._offsets, axis=1))
            heights.append(self.heights)
        if self.cfg.enemy_radius > 0 and len(self.world.enemy_pos):
            rel = self.world.enemy_pos - origin  # (M, 2)
            b = d @ rel.T  # (A, M) distance along the ray to the closest approach
            disc = b**2 - ((rel**2).sum(axis=1) - self.cfg.enemy_radius**2)[None]
            root = np.sqrt(np.maximum(disc, 0.0))
            hit = (disc >= 0) & (b + root > 0)
            t_in.append(np.where(hit, np.maximum(b - root, 0.0), np.inf))
            t_out.append(np.where(hit, b + root, -np.inf))
            heights.append(np.full(len(rel), self.cfg.enemy_height))
        wall = cast_rays(origin, angles, 1e6, self._walls)[:, None]  # the robot is inside: every ray hits
        t_in.append(wall)
        t_out.append(wall)
        heights.append(np.array([self.cfg.wall_height]))
        return np.concatenate(t_in, axis=1), np.concatenate(t_out, axis=1), np.concatenate(heights)

    def scan(self) -> np.ndarray:
        """One revolution: ``(beams, azimuths, 3) float32`` points in the robot frame (z up from the ground);
        NaN rows are no-returns."""
        lidar = self.cfg.lidar
        mount = lidar.mount_height
        t_in, t_out, height = self._solid_intervals(self.world.position, self.yaw + self.azimuth)
        tan = np.tan(self.elevation)[:, None, None]  # (B, 1, 1)
        z_in = mount + t_in[None] * tan  # (B, A, K) beam height where it reaches each solid
        z_out = mount + t_out[None] * tan
        side = np.isfinite(t_in)[None] & (z_in >= 0.0) & (z_in <= height)
        # A downward beam that passes over a solid's edge can land on its top before leaving it.
        top = np.isfinite(t_in)[None] & (z_in > height) & (z_out <= height) & (tan < 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_top = (height - mount) / tan
            t_ground = np.where(tan[..., 0] < 0, -mount / tan[..., 0], np.inf)  # (B, 1)
        t_hit = np.where(side, t_in[None], np.where(top, t_top, np.inf)).min(axis=2)
        t_hit = np.minimum(t_hit, t_ground)  # (B, A) horizontal distance to the first surface
        cos_el = np.cos(self.elevation)[:, None]
        rho = t_hit / cos_el
        rho = rho + self.noise.normal(0.0, lidar.range_noise, rho.shape)
        valid = np.isfinite(rho) & (rho >= lidar.min_range) & (rho <= lidar.max_range)
        valid &= self.noise.random(rho.shape) >= lidar.dropout
        horizontal = np.where(valid, rho * cos_el, np.nan)
        points = np.stack(
            [
                horizontal * np.cos(self.azimuth)[None],
                horizontal * np.sin(self.azimuth)[None],
                np.where(valid, mount + rho * np.sin(self.elevation)[:, None], np.nan),
            ],
            axis=-1,
        )
        return points.astype(np.float32)

    @property
    def stamp(self) -> float:
        """Simulated time of the current state (s)."""
        return self.world.t * self.cfg.world.dt

    def messages(self) -> dict[str, bytes]:
        """This step's payloads by key role: cloud, odom, goal, enemies (CDR for the ROS ones)."""
        cfg, world = self.cfg, self.world
        points = self.scan()
        beams, columns, _ = points.shape
        ranges = np.linalg.norm(points, axis=-1)
        extra = {
            "intensity": np.where(np.isfinite(ranges), 100.0 / (1.0 + ranges), 0.0).reshape(-1),
            "ring": np.repeat(np.arange(beams), columns),
            "time": np.tile(np.arange(columns) * (0.1 / columns), beams),
        }
        cloud = ros_msgs.make_pointcloud2(
            points.reshape(-1, 3), cfg.base_frame, self.stamp, layout=VELODYNE_LAYOUT, extra=extra, height=beams
        )
        x, y = world.position
        odom = ros_msgs.make_odometry(
            x, y, self.yaw, world.velocity[0], world.velocity[1], self.omega,
            frame_id=cfg.odom_frame, child_frame_id=cfg.base_frame, stamp=self.stamp,
        )  # fmt: skip
        return {
            "enemies": encode_enemies(world.enemies, world.enemy_velocity, self.stamp),
            "goal": ros_msgs.pose_stamped_cdr(*world.goal, frame_id=cfg.odom_frame, stamp=self.stamp),
            "odom": ros_msgs.serialize(odom),
            "cloud": ros_msgs.serialize(cloud),
        }

    # -- motion --------------------------------------------------------------------------------------------
    def apply(self, v: float, omega: float) -> StepResult:
        """One world step under the twist ``(v, omega)`` (unicycle heading, then the 2D integrator)."""
        if not (math.isfinite(v) and math.isfinite(omega)):
            self.invalid_commands += 1
            v, omega = 0.0, 0.0
        dt = self.cfg.world.dt
        self.omega = min(max(omega, -self.cfg.omega_max), self.cfg.omega_max)
        self.yaw = wrap_angle(self.yaw + self.omega * dt)
        if self.cfg.motion == "speed-loop":
            step = self.cfg.accel_max * dt
            v = self.speed + min(max(v - self.speed, -step), step)
            v = min(max(v, -self.world.cfg.v_max), self.world.cfg.v_max)
            self.speed = v
        return self.world.step(np.array([v * math.cos(self.yaw), v * math.sin(self.yaw)]))

    def result(self, missed_commands: int = 0) -> dict[str, Any]:
        """The episode's metrics (``World.metrics``) with its seeds; ``time_to_goal`` None unless success."""
        metrics = self.world.metrics()
        out: dict[str, Any] = {"map_seed": self.cfg.map_seed, "episode_seed": self.cfg.episode_seed}
        out.update({k: (None if math.isnan(v) else v) for k, v in metrics.items()})
        out["missed_commands"] = missed_commands
        out["invalid_commands"] = self.invalid_commands
        return out


def encode_result(result: dict[str, Any]) -> bytes:
    """The end-of-episode message: msgpack ``{"v": 1, map_seed, episode_seed, success, collision, ...}``."""
    return msgpack.packb({"v": PROTOCOL_VERSION, **result}, use_bin_type=True)


def decode_result(payload: bytes) -> dict[str, Any]:
    """Inverse of :func:`encode_result` (the fields without ``v``); ValueError for anything else."""
    try:
        message = msgpack.unpackb(payload, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types
        raise ValueError(f"sim result does not unpack: {exc}") from None
    if not isinstance(message, dict) or message.get("v") != PROTOCOL_VERSION or "success" not in message:
        raise ValueError(f"not a sim result message: {message!r:.200}")
    del message["v"]
    return message


class CommandBox:
    """The newest twist and when it arrived, with a wait for the next one."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._command: tuple[float, float] | None = None
        self._at = -math.inf
        self.malformed = 0

    def put(self, payload: bytes) -> None:
        """A Twist's CDR bytes arrived (malformed ones are counted)."""
        try:
            command = ros_msgs.decode_twist(payload)
        except ValueError:
            with self._cond:
                self.malformed += 1
            return
        with self._cond:
            self._command, self._at = command, time.monotonic()
            self._cond.notify_all()

    def wait_for(self, command: tuple[float, float], timeout: float) -> bool:
        """True once the newest twist is ``command`` (within ``timeout`` s)."""
        with self._cond:
            return self._cond.wait_for(lambda: self._command == command, timeout)

    def newest(self, max_age: float) -> tuple[float, float] | None:
        """The newest twist if it is at most ``max_age`` s old, else None."""
        with self._cond:
            return self._command if time.monotonic() - self._at <= max_age else None


class Acknowledgements:
    """The bridge's status messages: which cloud (stamp) was answered with which command."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._stamp: float | None = None
        self._command: tuple[float, float] = (0.0, 0.0)

    def put(self, status: Any) -> None:
        """A decoded status message arrived (one without a cloud_stamp and cmd acknowledges nothing)."""
        try:
            stamp, (v, omega) = status["cloud_stamp"], status["cmd"]
            stamp, command = float(stamp), (float(v), float(omega))
        except Exception:  # not a status message we can read (or no cloud yet): nothing acknowledged
            return
        with self._cond:
            self._stamp, self._command = stamp, command
            self._cond.notify_all()

    def wait(self, stamp: float, timeout: float) -> tuple[float, float] | None:
        """The command answering the cloud stamped ``stamp``, once acknowledged within ``timeout`` s."""
        with self._cond:
            if self._cond.wait_for(lambda: self._stamp is not None and abs(self._stamp - stamp) < 1e-6, timeout):
                return self._command
            return None


def _wait_matching(publishers: list[zenoh.Publisher], timeout: float, stop: threading.Event) -> bool:
    deadline = time.monotonic() + timeout
    while not all(p.matching_status.matching for p in publishers):
        if time.monotonic() > deadline or stop.wait(0.01):
            return False
    return True


RESEND_AFTER = 2.0
"""Lockstep: seconds without an answer after which a step's messages are published again (the first ones can
precede the bridge's subscriptions; best-effort DDS may lose one)."""


def drive_episode(
    robot: SimRobot,
    publish: Callable[[dict[str, bytes]], None],
    commands: CommandBox,
    acks: Acknowledgements,
    stop: threading.Event,
) -> int:
    """Step ``robot`` until its episode ends or ``stop``, whatever the transport: ``publish`` sends a step's
    :meth:`SimRobot.messages`, ``commands`` and ``acks`` hold what came back. Lockstep: the twist acknowledged
    for this step's cloud (resent every RESEND_AFTER s, up to connect_timeout for the first step and
    command_timeout after); real time: the newest twist at the next tick. Returns the steps that got no command
    (a zero one was applied)."""
    cfg = robot.cfg
    missed = 0
    next_tick = time.monotonic()
    first = True
    while not robot.world.done and not stop.is_set():
        messages = robot.messages()
        if cfg.lockstep:
            command = None
            deadline = time.monotonic() + (cfg.connect_timeout if first else cfg.command_timeout)
            while command is None and time.monotonic() < deadline and not stop.is_set():
                publish(messages)
                acknowledged = acks.wait(robot.stamp, min(RESEND_AFTER, max(deadline - time.monotonic(), 0.0)))
                # The transport may run the twist's callback after the status's: wait for that very twist.
                if acknowledged is not None and commands.wait_for(acknowledged, cfg.command_timeout):
                    command = acknowledged
            first = False
        else:
            publish(messages)
            next_tick += cfg.period
            if stop.wait(max(next_tick - time.monotonic(), 0.0)):
                break
            command = commands.newest(cfg.command_expiry)
        if command is None:
            missed += 1
            command = (0.0, 0.0)
        robot.apply(*command)
    return missed


def _unpack_status(payload: bytes) -> Any:
    try:
        return msgpack.unpackb(payload, raw=False)
    except Exception:  # not a status message we can read: it acknowledges nothing
        return None


def run_sim_robot(cfg: SimRobotConfig, session: zenoh.Session, stop: threading.Event | None = None) -> dict[str, Any]:
    """Run one episode over ``session`` (see the module doc); publish and return :meth:`SimRobot.result`.

    Raises TimeoutError when no bridge subscribes to the cloud and odometry within ``connect_timeout``.
    """
    stop = stop if stop is not None else threading.Event()
    robot = SimRobot(cfg)
    keys = cfg.keys()
    if cfg.lockstep and not keys["status"]:
        raise ValueError("lockstep needs the bridge's status_key (its acknowledgements)")
    block = zenoh.CongestionControl.BLOCK
    publishers = {
        name: session.declare_publisher(keys[name], congestion_control=block, express=True)
        for name in ("enemies", "goal", "odom", "cloud", "result")
        if keys[name]
    }
    commands = CommandBox()
    acks = Acknowledgements()
    subscribers = [session.declare_subscriber(keys["cmd_vel"], lambda s: commands.put(s.payload.to_bytes()))]
    if cfg.lockstep:
        subscribers.append(session.declare_subscriber(keys["status"], lambda s: acks.put(_unpack_status(s.payload.to_bytes()))))

    def publish(messages: dict[str, bytes]) -> None:
        for name, payload in messages.items():
            if name in publishers:
                publishers[name].put(payload)

    try:
        if not _wait_matching([publishers["cloud"], publishers["odom"]], cfg.connect_timeout, stop):
            raise TimeoutError(f"no bridge subscribed to {keys['cloud']!r} and {keys['odom']!r} within {cfg.connect_timeout} s")
        # The goal and enemies subscribers of a bridge are declared with the others; give them a moment.
        _wait_matching([p for n, p in publishers.items() if n in ("goal", "enemies")], 1.0, stop)
        log.info("sim robot: map %d episode %d, a bridge is subscribed; driving", cfg.map_seed, cfg.episode_seed)
        missed = drive_episode(robot, publish, commands, acks, stop)
        result = robot.result(missed)
        result["malformed_commands"] = commands.malformed
        if "result" in publishers:
            publishers["result"].put(encode_result(result))
        log.info(
            "sim robot: map %d episode %d done: success %s collision %s steps %d exposure %.2f s (missed %d)",
            cfg.map_seed, cfg.episode_seed, result["success"], result["collision"], result["steps"],
            result["exposure"], missed,
        )  # fmt: skip
        return result
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        for publisher in publishers.values():
            publisher.undeclare()


def sim_for_bridge(robot: SimRobotConfig, bridge: BridgeConfig) -> SimRobotConfig:
    """``robot`` publishing and subscribing on exactly the keys ``bridge`` uses."""
    return dataclasses.replace(
        robot,
        namespace=bridge.namespace,
        cloud_topic=bridge.cloud_topic,
        odom_topic=bridge.odom_topic,
        cmd_vel_topic=bridge.cmd_vel_topic,
        goal_topic=bridge.goal_topic,
        enemies_key=bridge.enemies_key,
        status_key=bridge.status_key,
    )


def drive_in_process(
    robot: SimRobot, planner: BridgePlanner, timings: dict[str, list[float]] | None = None
) -> dict[str, Any]:
    """Run ``robot``'s episode with ``planner`` in this thread, through the same bytes and decoders the
    Zenoh bridge uses (no transport): a lockstep run gives the same episode. Returns :meth:`SimRobot.result`.

    With ``timings``, appends per control period the seconds spent in: sensors (the simulated robot), decode
    (CDR + enemies message), perceive (PolyGen + persistence), act (decision when due + controller), and
    under "decided" 1.0 for a period with a high-level decision, else 0.0.
    """
    cfg = planner.cfg
    defaults = enemy_defaults(cfg)
    while not robot.world.done:
        t0 = time.perf_counter()
        messages = robot.messages()
        t1 = time.perf_counter()
        pose = odometry_in_map(ros_msgs.odometry_pose(ros_msgs.decode_odometry(messages["odom"])), cfg.odom_to_map)
        enemies = enemies_in_map(decode_enemies(messages["enemies"], **defaults), cfg.odom_to_map) if cfg.enemies_key else None
        points = ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(messages["cloud"]))
        t2 = time.perf_counter()
        planner.perceive(points, (pose.x, pose.y, pose.yaw), enemies)
        decisions = planner.decision_count
        t3 = time.perf_counter()
        command = planner.act(pose, enemies)
        t4 = time.perf_counter()
        if timings is not None:
            decided = float(planner.decision_count > decisions)
            for name, value in (("sensors", t1 - t0), ("decode", t2 - t1), ("perceive", t3 - t2), ("act", t4 - t3), ("decided", decided)):
                timings.setdefault(name, []).append(value)
        robot.apply(command.v, command.omega)
    return robot.result()


def run_bridged_episode(
    bridge_cfg: BridgeConfig, robot_cfg: SimRobotConfig, selector: Selector | None = None, bridge_type: type[Bridge] = Bridge
) -> tuple[dict[str, Any], dict[str, int]]:
    """One lockstep episode: the simulated robot and a :class:`Bridge` (or ``bridge_type``, e.g. bench/bridge.py's
    timing subclass) in this process, each with its own Zenoh session on a free loopback port (scouting off).
    Returns (the robot's result, the bridge's stats).

    Forces trigger 'cloud' on the bridge, lockstep on the robot and the bridge's key names on the robot.
    """
    from common.zenoh_session import free_tcp_endpoint, open_session

    bridge_cfg = dataclasses.replace(bridge_cfg, trigger="cloud")
    robot_cfg = dataclasses.replace(sim_for_bridge(robot_cfg, bridge_cfg), lockstep=True)
    zcfg = ZenohConfig(endpoint=free_tcp_endpoint())
    robot_session = open_robot_session(zcfg)
    bridge_session = open_session(zcfg, "bridge")
    stop = threading.Event()
    try:
        bridge = bridge_type(bridge_cfg, bridge_session, selector)
        thread = threading.Thread(target=bridge.run, args=(stop,), name="bridge", daemon=True)
        thread.start()
        try:
            result = run_sim_robot(robot_cfg, robot_session, stop)
        finally:
            stop.set()
            thread.join(timeout=10.0)
            bridge.close()
        return result, dict(bridge.stats)
    finally:
        bridge_session.close()
        robot_session.close()


@dataclasses.dataclass
class SimRobotApp:
    """`python -m actors.bridge.sim_robot`: a simulated robot that listens on --endpoint for a bridge."""

    robot: SimRobotConfig = dataclasses.field(default_factory=SimRobotConfig)
    """The simulated robot."""
    zenoh: ZenohConfig = dataclasses.field(default_factory=lambda: ZenohConfig(endpoint="tcp/127.0.0.1:7447"))
    """Zenoh session; the robot listens on zenoh.endpoint (where zenoh-bridge-ros2dds would)."""


def open_robot_session(zcfg: ZenohConfig) -> zenoh.Session:
    """The robot side's session: it listens on the endpoint, as zenoh-bridge-ros2dds on a robot does."""
    from common.zenoh_session import open_session

    if zcfg.config_file:
        return open_session(zcfg, "sim-robot")
    return open_session(zcfg, "sim-robot", listen=[zcfg.endpoint], connect=list(zcfg.connect))


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``python -m actors.bridge.sim_robot``."""
    from common.config import ConfigError, parse_cli
    from common.zenoh_session import ZenohSessionError

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        app = parse_cli(SimRobotApp, sys.argv[1:] if argv is None else argv, __doc__)
        session = open_robot_session(app.zenoh)
    except (ConfigError, ValueError, ZenohSessionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        result = run_sim_robot(app.robot, session)
    except TimeoutError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        session.close()
    print(msgpack.unpackb(encode_result(result)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
