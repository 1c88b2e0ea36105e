"""The 3D-transfer bridge (SPEC section 6, paper section VI-B): ROS 2 sensor messages in, a Twist out.

One control period, on a robot or a Unity scene reached through ``zenoh-bridge-ros2dds``:

    PointCloud2 + Odometry (CDR)  ->  robot-frame points, map-frame pose
      -> PolyGen -> persistence filter -> Obstacles (convex polygons, map frame)
      -> at a decision: candidates + features + k-step history, exactly as in 2D (common.candidates,
         common.features), in the pipeline the checkpoint records (common.pipeline)
         -> selector: the 2D DTQN weights ('dtqn') or always the goal ('goal') -> subgoal
      -> the 2D tracker, unchanged (HidingTracker.steer, or PotentialFieldController.force in the paper
         configuration) -> force_to_twist -> Twist CDR on cmd_vel

The pieces:

- :class:`BridgeConfig`: every knob (key names, timing, perception, limits, selector).
- :func:`decode_enemies` / :func:`encode_enemies`: the enemies message, msgpack
  ``{"v": 1, "enemies": [{"x", "y", "heading", "aperture", "fov_range", "ring_range", "vx", "vy"}, ...]}``
  (only x, y, heading are required; see :func:`decode_enemies`). Bad messages are dropped and counted.
- :class:`BridgePlanner`: perception, decisions and control with no I/O (tests and bench/bridge.py call it).
- :class:`Bridge`: the Zenoh side: subscribers that only store the newest bytes, one control period at a time
  (decode, plan, publish), the stale-input watchdog (zero twist), progress log lines, a status message.

Decision rule as in ``actors.env.HavenNavEnv`` (the same ``common.candidates.subgoal_reached``): the high
level re-decides after ``candidates.decision_steps`` control periods, or earlier when the paper's subgoal is
reached; the tracker follows the subgoal every period in between. Safety: the twist is zero until
the persistence filter has seen ``t_pers`` clouds, whenever the cloud or the odometry is older than
``stale_timeout`` (wall clock, by arrival time, so robot and bridge clocks need not agree), at the goal, and
on stop.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Mapping
from typing import Any, Protocol

import msgpack
import numpy as np
import zenoh

from actors.bridge import ros_msgs
from actors.bridge.command import Pose2D, force_to_twist, wrap_angle
from actors.bridge.polygen import PersistenceFilter, PolyGenConfig, polygen
from actors.controller import PotentialFieldController
from actors.policies.goal import GoalPolicy
from actors.tracker import HidingTracker
from common.candidates import centroids, make_candidates, subgoal_reached
from common.config import TRACKERS, CandidateConfig, ControllerConfig, EnvConfig, TrackerConfig, WorldConfig
from common.features import History, candidate_features
from common.geometry import EnemyState, Obstacles, box_edges, seen_by, visibility_polygons, visibility_union
from common.wire import PROTOCOL_VERSION, WireError

log = logging.getLogger(__name__)

_WORLD = WorldConfig()
_FORBIDDEN_KEY_CHARS = set("*$?#@ ")
ENEMIES_MAX_BYTES = 1 << 16
"""Largest enemies payload accepted (about 500 enemies' worth); bigger ones are dropped as 'oversized'."""
SELECTORS = ("dtqn", "goal")
TRIGGERS = ("timer", "cloud")


def ros_topic_key(namespace: str, topic: str) -> str:
    """The Zenoh key under which ``zenoh-bridge-ros2dds`` (with its ``namespace`` option) carries ``topic``.

    The bridge prefixes every routed topic with its namespace and drops the leading '/': topic ``/cmd_vel``
    (or ``cmd_vel``) with namespace ``/robot1`` is key ``robot1/cmd_vel``; with the default namespace ``/``
    it is ``cmd_vel``. An empty topic gives "" (that input is off). Raises ValueError for a name that is not
    a valid, wildcard-free key.
    """
    if not topic:
        return ""
    key = "/".join(part for part in (namespace.strip("/"), topic.strip("/")) if part)
    return validate_key(key, f"topic {topic!r} in namespace {namespace!r}")


def validate_key(key: str, what: str) -> str:
    """``key`` if it is a concrete Zenoh key (no wildcards, no empty chunks), else ValueError naming ``what``."""
    if _FORBIDDEN_KEY_CHARS & set(key):
        raise ValueError(f"{what}: key {key!r} must not contain any of {''.join(sorted(_FORBIDDEN_KEY_CHARS))!r}")
    try:
        zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        raise ValueError(f"{what}: {key!r} is not a valid Zenoh key ({exc})") from None
    return key


@dataclasses.dataclass
class BridgeConfig:
    """The 3D-transfer bridge: key names, timing, perception, command limits and the subgoal selector.

    Positions are in the map frame the DTQN was trained in (SPEC section 1: workspace [-5, 15]^2, goal
    (14, 14)); ``odom_to_map`` places the robot's odometry frame in it.
    """

    namespace: str = ""
    """ROS namespace configured on zenoh-bridge-ros2dds (its ``namespace`` option); prefixed to the four ROS
    topics below to form their Zenoh keys ('' or '/' = none)."""
    cloud_topic: str = "points"
    """sensor_msgs/PointCloud2 topic (robot or sensor frame)."""
    odom_topic: str = "odom"
    """nav_msgs/Odometry topic (pose in the odometry frame, twist in the child frame, as REP 105 says)."""
    cmd_vel_topic: str = "cmd_vel"
    """geometry_msgs/Twist topic the bridge publishes (linear.x = v, angular.z = omega)."""
    goal_topic: str = "goal_pose"
    """geometry_msgs/PoseStamped topic that sets the goal (RViz's '2D Goal Pose'), in the odometry's frame;
    '' = only ``goal``."""
    enemies_key: str = "haven/enemies"
    """Zenoh key (used verbatim, not a ROS topic) of the msgpack enemies message; '' = no enemies."""
    status_key: str = "haven/bridge/status"
    """Zenoh key (verbatim) where the bridge publishes a msgpack status after each control period's twist;
    its ``cloud_stamp`` tells a lockstep simulator which cloud the twist answers. '' = none."""
    period: float = _WORLD.dt
    """Control period in s: the 2D dt, used for omega = wrap(dtheta) / period and for counting the hold."""
    trigger: str = "timer"
    """'timer': one control period every ``period`` s of wall time (a robot); 'cloud': one per received
    point cloud (a simulator stepping in lockstep with the bridge, or a LiDAR whose rate is the period)."""
    stale_timeout: float = 1.0
    """Zero twist while the newest cloud or odometry arrived longer ago than this (s)."""
    sync_timeout: float = 0.1
    """A cloud waits up to this long (s) for the odometry, and a stamped enemies message, of its header stamp
    or later (Zenoh may deliver different keys out of order); 0 = use the newest as they are."""
    enemies_timeout: float = 1.0
    """Enemies older than this (s) are forgotten: the bridge then plans as if no enemy were present."""
    goal: tuple[float, float] | None = _WORLD.goal
    """Goal (m, map frame) until one arrives on ``goal_topic``; None = wait for that topic."""
    goal_radius: float = _WORLD.goal_radius
    """The robot has arrived (zero twist, no more decisions) within this distance of the goal (m)."""
    bounds: tuple[float, float, float, float] = _WORLD.bounds
    """Workspace (xmin, ymin, xmax, ymax) in m: the controller's walls and the edges enemy rays stop at."""
    wall_margin: float = 0.3
    """Points within this distance inside ``bounds`` (or outside them) are wall returns and skipped by PolyGen,
    unless ``polygen.window`` is set explicitly; negative = keep every point."""
    agent_radius: float = _WORLD.agent_radius
    """Robot radius (m) for the controller and the candidates' approach points."""
    v_ref: float = _WORLD.v_max
    """Speed the potential field is scaled to (the 2D world's v_max the weights were trained with)."""
    v_max: float = _WORLD.v_max
    """Cap on the commanded forward speed |linear.x| (m/s)."""
    omega_max: float = 3.0
    """Cap on the commanded yaw rate |angular.z| (rad/s): set the robot's limit (TurtleBot3 2.8, Jackal 4)."""
    heading_scaling: bool = False
    """Scale v by max(cos(heading error), 0) so the robot turns in place before driving (off = the paper's
    v = |F|)."""
    odom_to_map: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Pose (x, y, yaw) of the robot's world frame - the frame of its odometry, goal and enemies messages - in
    the map frame the DTQN was trained in (a static transform)."""
    cloud_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Planar pose (x, y, yaw) of the cloud's frame in the robot frame (LiDAR mounting); its height goes in
    ``polygen.sensor_height``."""
    polygen: PolyGenConfig = dataclasses.field(default_factory=PolyGenConfig)
    """PolyGen parameters (height band, range, grid, morphology, clustering, hulls)."""
    t_pers: int = 3
    """Persistence: an obstacle is used once it was seen in at least this many of the last frames."""
    persistence_window: int = 5
    """Persistence: frames an obstacle's record spans (and after which an unseen obstacle is forgotten)."""
    match_distance: float = 0.5
    """Persistence: a detection continues a track whose centroid is within this distance (m) ..."""
    match_iou: float = 0.3
    """... or whose polygon it overlaps with at least this IoU."""
    enemy_clear_radius: float = 0.5
    """Cloud points within this distance (m) of a reported enemy are the enemy's body, not an obstacle."""
    enemy_aperture_deg: float = _WORLD.fov_aperture_deg
    """Full FoV aperture (deg) for an enemy whose message omits 'aperture'."""
    enemy_fov_range: float = _WORLD.fov_range
    """FoV range (m) for an enemy whose message omits 'fov_range'."""
    enemy_ring_range: float = _WORLD.ring_range
    """Proximity-ring range (m) for an enemy whose message omits 'ring_range'."""
    enemy_speed: float = _WORLD.enemy_speed
    """Speed (m/s) along its heading assumed for an enemy whose message omits 'vx'/'vy' (the 2D model)."""
    max_enemies: int = 64
    """An enemies message listing more is dropped ('range')."""
    n_rays: int = _WORLD.n_rays
    """Rays per enemy visibility polygon (candidate masking), as in 2D."""
    selector: str = "dtqn"
    """'dtqn': the trained DTQN of ``checkpoint``; 'goal': always the goal candidate (no weights needed)."""
    checkpoint: str = ""
    """Learner checkpoint (the same file the 2D evaluation loads) for selector 'dtqn'."""
    hysteresis: float = 0.15
    """beta_H: bonus on the previous subgoal at act time (SPEC section 3)."""
    progress_seconds: float = 5.0
    """Seconds between progress log lines; 0 = none."""
    candidates: CandidateConfig = dataclasses.field(default_factory=CandidateConfig)
    """Candidates, masks, features, history and the decision hold H = decision_steps control periods, as in
    training. With selector 'dtqn' the checkpoint's pipeline replaces this, the tracker and its settings."""
    controller: ControllerConfig = dataclasses.field(default_factory=ControllerConfig)
    """Potential-field weights and gains (tracker 'pf'), as in training."""
    tracker: str = "hiding"
    """Low-level tracker: 'hiding' (the default's, actors/tracker.py) or 'pf' (the paper's potential field)."""
    hiding: TrackerConfig = dataclasses.field(default_factory=TrackerConfig)
    """The hiding tracker's settings, as in training."""

    def __post_init__(self) -> None:
        if self.goal is not None:  # a TOML file gives a list
            if len(self.goal) != 2:
                raise ValueError(f"bridge goal must be (x, y) or None, got {self.goal!r}")
            self.goal = (float(self.goal[0]), float(self.goal[1]))
        positive = ("period", "stale_timeout", "enemies_timeout", "goal_radius", "agent_radius", "v_ref", "v_max",
                    "omega_max", "match_distance")  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"bridge {name} must be a positive number, got {value!r}")
        if self.trigger not in TRIGGERS:
            raise ValueError(f"bridge trigger must be one of {TRIGGERS}, got {self.trigger!r}")
        if self.tracker not in TRACKERS:
            raise ValueError(f"bridge tracker must be one of {TRACKERS}, got {self.tracker!r}")
        if self.selector not in SELECTORS:
            raise ValueError(f"bridge selector must be one of {SELECTORS}, got {self.selector!r}")
        x0, y0, x1, y1 = self.bounds
        if not (x0 < x1 and y0 < y1):
            raise ValueError(f"bridge bounds must be (xmin, ymin, xmax, ymax) with min < max, got {self.bounds}")
        if not (math.isfinite(self.sync_timeout) and self.sync_timeout >= 0):
            raise ValueError(f"bridge sync_timeout must be >= 0, got {self.sync_timeout!r}")
        if self.max_enemies < 0 or self.n_rays < 4 or self.enemy_clear_radius < 0:
            raise ValueError("bridge max_enemies and enemy_clear_radius must be >= 0 and n_rays >= 4")
        for name in ("cloud_topic", "odom_topic", "cmd_vel_topic"):
            if not getattr(self, name):
                raise ValueError(f"bridge {name} must not be empty")
        self.keys()  # every key name checked up front

    def keys(self) -> dict[str, str]:
        """The Zenoh key of each input and output ('' = off): cloud, odom, cmd_vel, goal, enemies, status."""
        keys = {
            name: ros_topic_key(self.namespace, getattr(self, f"{name}_topic"))
            for name in ("cloud", "odom", "cmd_vel", "goal")
        }
        for name in ("enemies", "status"):
            value = getattr(self, f"{name}_key")
            keys[name] = validate_key(value, f"bridge {name}_key") if value else ""
        return keys

    def polygen_config(self) -> PolyGenConfig:
        """``polygen`` with its grid window cropped to the workspace less ``wall_margin`` (wall returns out)."""
        if self.polygen.window is not None or self.wall_margin < 0:
            return self.polygen
        x0, y0, x1, y1 = self.bounds
        m = self.wall_margin
        return dataclasses.replace(self.polygen, window=(x0 + m, y0 + m, x1 - m, y1 - m))


# ------------------------------------------------------------------------------------------- enemies message


@dataclasses.dataclass(frozen=True)
class EnemyReport:
    """One decoded enemies message."""

    state: EnemyState
    """Positions, headings, apertures and the (shared) FoV and ring ranges."""
    velocity: np.ndarray
    """(M, 2) velocities in m/s, for the controller's anticipation term."""
    widened: bool
    """The enemies gave different ranges; every enemy got the largest (EnemyState holds one of each, and
    overestimating what an enemy sees is the safe side)."""
    stamp: float | None = None
    """The message's 'stamp' (s, the clock of the clouds' header stamps), if it had one."""


def no_enemies(fov_range: float = _WORLD.fov_range, ring_range: float = _WORLD.ring_range) -> EnemyReport:
    """An empty report (nothing known about enemies)."""
    state = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), fov_range, ring_range)
    return EnemyReport(state, np.zeros((0, 2)), False)


def enemy_defaults(cfg: BridgeConfig) -> dict[str, Any]:
    """The :func:`decode_enemies` keyword arguments ``cfg`` implies (its defaults for omitted fields)."""
    return {
        "aperture_deg": cfg.enemy_aperture_deg,
        "fov_range": cfg.enemy_fov_range,
        "ring_range": cfg.enemy_ring_range,
        "speed": cfg.enemy_speed,
        "max_enemies": cfg.max_enemies,
    }


def _number(entry: Mapping[str, Any], key: str, index: int, default: float | None = None) -> float:
    if key not in entry:
        if default is None:
            raise WireError("missing_key", f"enemies[{index}] lacks {key!r}")
        return default
    value = entry[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WireError("type", f"enemies[{index}].{key} must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise WireError("non_finite", f"enemies[{index}].{key} is {value}")
    return float(value)


def decode_enemies(
    payload: bytes | bytearray | memoryview,
    *,
    aperture_deg: float = _WORLD.fov_aperture_deg,
    fov_range: float = _WORLD.fov_range,
    ring_range: float = _WORLD.ring_range,
    speed: float = _WORLD.enemy_speed,
    max_enemies: int = 64,
    max_bytes: int = ENEMIES_MAX_BYTES,
) -> EnemyReport:
    """Decode and validate an enemies message; any flaw raises :class:`common.wire.WireError` (``reason``).

    Layout (msgpack map, map frame, SI units, angles in rad)::

        {"v": 1, "stamp": 12.5, "enemies": [{"x": 3.0, "y": 4.0, "heading": 1.57,
                                             "aperture": 1.047, "fov_range": 5.0, "ring_range": 1.5,
                                             "vx": 0.0, "vy": 0.3, "id": "guard-1"}, ...]}

    ``stamp`` is optional (a finite number: the time of the clouds' header stamps the positions belong to).
    Per enemy, x, y and heading are required; ``aperture`` (full sector angle, (0, 2 pi]), ``fov_range`` and
    ``ring_range`` (>= 0) default to the keyword arguments; ``vx``/``vy`` (both or neither) default to
    ``speed`` along the heading. Unknown fields (``id``, ...) are ignored; an empty list means no
    enemy is present.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise WireError("oversized", f"enemies payload of {len(payload)} bytes exceeds {max_bytes}")
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # msgpack raises several unrelated types (ExtraData, FormatError, ...)
        raise WireError("not_msgpack", f"enemies payload does not unpack: {exc}") from None
    if not isinstance(message, dict):
        raise WireError("not_map", f"enemies message must be a map, got {type(message).__name__}")
    if message.get("v") != PROTOCOL_VERSION:
        raise WireError("version", f"enemies message version {message.get('v')!r}, expected {PROTOCOL_VERSION}")
    if "enemies" not in message:
        raise WireError("missing_key", "enemies message lacks 'enemies'")
    stamp = message.get("stamp")
    if stamp is not None and (isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not math.isfinite(stamp)):
        raise WireError("type", f"enemies 'stamp' must be a finite number, got {stamp!r}")
    entries = message["enemies"]
    if not isinstance(entries, list):
        raise WireError("type", f"'enemies' must be a list, got {type(entries).__name__}")
    if len(entries) > max_enemies:
        raise WireError("range", f"{len(entries)} enemies exceed the limit of {max_enemies}")
    m = len(entries)
    pos, heading, aperture = np.zeros((m, 2)), np.zeros(m), np.zeros(m)
    velocity, fov, ring = np.zeros((m, 2)), np.zeros(m), np.zeros(m)
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise WireError("type", f"enemies[{i}] must be a map, got {type(entry).__name__}")
        pos[i] = _number(entry, "x", i), _number(entry, "y", i)
        heading[i] = _number(entry, "heading", i)
        aperture[i] = _number(entry, "aperture", i, math.radians(aperture_deg))
        fov[i] = _number(entry, "fov_range", i, fov_range)
        ring[i] = _number(entry, "ring_range", i, ring_range)
        if not 0.0 < aperture[i] <= 2 * math.pi:
            raise WireError("range", f"enemies[{i}].aperture {aperture[i]} is outside (0, 2 pi]")
        if fov[i] < 0 or ring[i] < 0:
            raise WireError("range", f"enemies[{i}] has a negative range ({fov[i]}, {ring[i]})")
        if ("vx" in entry) != ("vy" in entry):
            raise WireError("missing_key", f"enemies[{i}] gives only one of 'vx' and 'vy'")
        if "vx" in entry:
            velocity[i] = _number(entry, "vx", i), _number(entry, "vy", i)
        else:
            velocity[i] = speed * math.cos(heading[i]), speed * math.sin(heading[i])
    shared_fov = float(fov.max()) if m else fov_range
    shared_ring = float(ring.max()) if m else ring_range
    widened = bool(m) and (bool(np.any(fov != shared_fov)) or bool(np.any(ring != shared_ring)))
    state = EnemyState(pos, heading, aperture, shared_fov, shared_ring)
    return EnemyReport(state, velocity, widened, None if stamp is None else float(stamp))


def encode_enemies(state: EnemyState, velocity: np.ndarray | None = None, stamp: float | None = None) -> bytes:
    """The enemies message of :func:`decode_enemies` for ``state`` (velocities optional)."""
    entries = []
    for i in range(state.count):
        entry = {
            "x": float(state.pos[i, 0]),
            "y": float(state.pos[i, 1]),
            "heading": float(state.heading[i]),
            "aperture": float(state.aperture[i]),
            "fov_range": float(state.fov_range),
            "ring_range": float(state.ring_range),
        }
        if velocity is not None:
            entry["vx"], entry["vy"] = float(velocity[i, 0]), float(velocity[i, 1])
        entries.append(entry)
    message: dict[str, Any] = {"v": PROTOCOL_VERSION, "enemies": entries}
    if stamp is not None:
        message["stamp"] = float(stamp)
    return msgpack.packb(message, use_bin_type=True)


# ------------------------------------------------------------------------------------------------ selectors


class Selector(Protocol):
    """Chooses a candidate index from the DTQN observation (``actors.policies.base.SubgoalPolicy``)."""

    def reset(self) -> None: ...

    def select(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int: ...


def make_selector(cfg: BridgeConfig) -> Selector:
    """The selector ``cfg.selector`` names; 'dtqn' loads ``cfg.checkpoint`` (ValueError when it is unusable)."""
    if cfg.selector == "goal":
        return GoalPolicy()
    if not cfg.checkpoint:
        raise ValueError("selector 'dtqn' needs a checkpoint (--bridge.checkpoint FILE), or use --bridge.selector goal")
    from actors.policies.haven import HavenPolicy

    policy = HavenPolicy(checkpoint=cfg.checkpoint, hysteresis=cfg.hysteresis)
    policy.env_config(EnvConfig())  # a network that cannot read its own pipeline's features fails here
    return policy


def planner_pipeline(cfg: BridgeConfig, selector: Selector) -> EnvConfig:
    """What the planner builds: the selector's checkpoint pipeline (candidates, features, k, H, tracker) when
    it has one, else the bridge config's own; the world part is the bridge's."""
    world = WorldConfig(bounds=cfg.bounds, dt=cfg.period, v_max=cfg.v_ref, agent_radius=cfg.agent_radius)
    own = EnvConfig(world=world, candidates=cfg.candidates, controller=cfg.controller, tracker=cfg.tracker, hiding=cfg.hiding)
    if hasattr(selector, "env_config"):
        from actors.rollout import policy_env

        return policy_env(selector, own)
    return own


# ------------------------------------------------------------------------------------------------- planner


def compose(pose: Pose2D, offset: tuple[float, float, float]) -> Pose2D:
    """``pose`` followed by ``offset`` expressed in ``pose``'s frame (planar transform composition)."""
    x, y, yaw = pose
    dx, dy, dyaw = offset
    c, s = math.cos(yaw), math.sin(yaw)
    return x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(yaw + dyaw)


def odometry_in_map(pose: ros_msgs.OdometryPose, odom_to_map: tuple[float, float, float]) -> ros_msgs.OdometryPose:
    """An odometry-frame pose and velocity expressed in the map frame."""
    x, y, yaw = compose((odom_to_map[0], odom_to_map[1], odom_to_map[2]), (pose.x, pose.y, pose.yaw))
    c, s = math.cos(odom_to_map[2]), math.sin(odom_to_map[2])
    return ros_msgs.OdometryPose(x, y, yaw, c * pose.vx - s * pose.vy, s * pose.vx + c * pose.vy)


def enemies_in_map(report: EnemyReport, odom_to_map: tuple[float, float, float]) -> EnemyReport:
    """An enemies report from the robot's world frame into the map frame (positions, headings, velocities)."""
    if odom_to_map == (0.0, 0.0, 0.0):
        return report
    tx, ty, yaw = odom_to_map
    rotation = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    s = report.state
    state = EnemyState(s.pos @ rotation.T + (tx, ty), s.heading + yaw, s.aperture, s.fov_range, s.ring_range)
    return dataclasses.replace(report, state=state, velocity=report.velocity @ rotation.T)


@dataclasses.dataclass(frozen=True)
class Command:
    """One control period's output."""

    v: float
    """Forward speed (m/s), Twist linear.x."""
    omega: float
    """Yaw rate (rad/s), Twist angular.z."""
    state: str
    """Why: 'track' (following a subgoal), 'arrived', 'warmup' (persistence filter not yet filled),
    'no_goal', 'stale' (inputs too old) or 'stopped'."""
    force: tuple[float, float] = (0.0, 0.0)
    """What the tracker asked for (map frame) when tracking: the potential field's F_tot, or the hiding tracker's
    velocity target."""


@dataclasses.dataclass(frozen=True)
class Decision:
    """One high-level decision."""

    index: int
    """Chosen candidate slot (0 = the goal)."""
    candidate_id: int
    """The chosen candidate's identity (common.candidates.Candidates.ids): the hysteresis bonus follows it."""
    mask: np.ndarray
    """(C,) validity mask the choice was made under."""
    target: np.ndarray
    """(2,) the chosen subgoal (the candidate's centroid, or the goal)."""
    approach: np.ndarray
    """(2,) the candidate's approach point, which the controller drives to as in 2D (arrival within
    approach_reached also counts)."""
    n_obstacles: int
    """Obstacles known at the decision."""


class BridgePlanner:
    """Perception, decisions and control for one robot, free of I/O (the bridge's core).

    ``perceive`` takes each new cloud; ``act`` turns the newest pose and enemies into a command once per
    control period. Both run on the caller's thread.
    """

    def __init__(self, cfg: BridgeConfig, selector: Selector | None = None):
        self.cfg = cfg
        self.selector = selector if selector is not None else make_selector(cfg)
        self.polygen_config = cfg.polygen_config()
        self.persistence = PersistenceFilter(cfg.t_pers, cfg.persistence_window, cfg.match_distance, cfg.match_iou)
        self.pipeline = pipeline = planner_pipeline(cfg, self.selector)
        self.candidates = pipeline.candidates
        self.controller = PotentialFieldController(pipeline.controller, cfg.v_ref, cfg.agent_radius, cfg.bounds)
        self.tracker = HidingTracker(pipeline.hiding) if pipeline.tracker == "hiding" else None
        self.periods = 0
        self.history = History(self.candidates.history, self.candidates.history_mode)
        self.wall_edges = box_edges(cfg.bounds)
        self.goal: np.ndarray | None = None if cfg.goal is None else np.array(cfg.goal, dtype=float)
        self.obstacles = Obstacles([])
        self.obstacle_centroids = np.zeros((0, 2))
        self.frames = 0
        self.decision_count = 0
        self.invalid_choices = 0
        self.reset_episode()

    def reset_episode(self) -> None:
        """Start a new run to the goal: history, hysteresis, subgoal and stall detection are cleared (the
        obstacle map is kept: the world did not change)."""
        self.history.reset()
        self.selector.reset()
        self.controller.reset()
        self.decision: Decision | None = None
        self.periods_since_decision = 0

    def reset_map(self) -> None:
        """Forget every obstacle as well (a new world, a relocalization)."""
        self.persistence.reset()
        self.obstacles = Obstacles([])
        self.obstacle_centroids = np.zeros((0, 2))
        self.frames = 0
        self.reset_episode()

    def set_goal(self, goal: tuple[float, float] | np.ndarray) -> bool:
        """Adopt a goal; a new one (moved by more than 1 cm) starts a new episode. True when it changed."""
        goal = np.asarray(goal, dtype=float).reshape(2)
        if not np.isfinite(goal).all():
            raise ValueError(f"goal must be finite, got {goal}")
        if self.goal is not None and float(np.hypot(*(goal - self.goal))) <= 0.01:
            return False
        self.goal = goal
        self.reset_episode()
        return True

    def perceive(self, points: np.ndarray, pose: Pose2D, enemies: EnemyReport | None = None) -> None:
        """One cloud: robot-frame ``(N, 3)`` points seen from robot pose ``(x, y, yaw)`` (map frame) ->
        PolyGen -> persistence filter -> the obstacle set ``act`` uses."""
        sensor = compose(pose, self.cfg.cloud_offset)
        if enemies is not None and enemies.state.count and self.cfg.enemy_clear_radius > 0:
            points = self._without_enemy_bodies(points, sensor, enemies.state.pos)
        stable = self.persistence.update(polygen(points, sensor, self.polygen_config))
        self.obstacles = Obstacles(stable)
        self.obstacle_centroids = centroids(stable)
        self.frames += 1

    def _without_enemy_bodies(self, points: np.ndarray, sensor: Pose2D, enemy_pos: np.ndarray) -> np.ndarray:
        x, y, yaw = sensor
        c, s = math.cos(yaw), math.sin(yaw)
        px = x + c * points[:, 0] - s * points[:, 1]
        py = y + s * points[:, 0] + c * points[:, 1]
        d2 = (px[:, None] - enemy_pos[None, :, 0]) ** 2 + (py[:, None] - enemy_pos[None, :, 1]) ** 2
        return points[~(d2 <= self.cfg.enemy_clear_radius**2).any(axis=1)]  # NaN points stay (PolyGen drops them)

    def act(self, pose: ros_msgs.OdometryPose, enemies: EnemyReport | None = None) -> Command:
        """One control period from the map-frame pose: decide if due, then the controller's force as a twist."""
        cfg = self.cfg
        if self.goal is None:
            return Command(0.0, 0.0, "no_goal")
        pos = np.array([pose.x, pose.y])
        if float(np.hypot(*(pos - self.goal))) <= cfg.goal_radius:
            return Command(0.0, 0.0, "arrived")
        if self.frames < cfg.t_pers:
            return Command(0.0, 0.0, "warmup")
        report = enemies if enemies is not None else no_enemies(cfg.enemy_fov_range, cfg.enemy_ring_range)
        state = report.state
        seeing = np.flatnonzero(seen_by(pos[None], state, self.obstacles.edges)[0])
        vel = np.array([pose.vx, pose.vy])
        if self._decision_due(pos):
            self._decide(pos, vel, state, seeing, report.velocity)
        if self.tracker is not None:
            force = self.tracker.steer(
                self.pipeline.world, self.obstacles, self.periods, pos, vel, self.decision.approach, state, report.velocity
            )
        else:
            force = self.controller.force(
                pos, self.decision.approach, self.obstacles, state, report.velocity, seeing, self._cover()
            )
        self.periods += 1
        v, omega = force_to_twist(force, pose.yaw, cfg.period, cfg.v_max, cfg.omega_max, cfg.heading_scaling)
        self.periods_since_decision += 1
        return Command(v, omega, "track", (float(force[0]), float(force[1])))

    def _cover(self) -> int:
        """The obstacle the current subgoal takes cover behind, as in 2D (-1 for the goal). Perceived polygons
        are rebuilt every frame, so it is found again each period: the one nearest the approach point."""
        d = self.decision
        if d.index == 0:
            return -1
        cc = self.candidates
        ax, ay = float(d.approach[0]), float(d.approach[1])
        near = self.obstacles.near_list(ax, ay, self.cfg.agent_radius + cc.approach_margin + 0.3)
        return min(near, key=lambda hit: hit[2])[3] if near else -1

    def _decision_due(self, pos: np.ndarray) -> bool:
        d = self.decision
        if d is None or self.periods_since_decision >= self.candidates.decision_steps:
            return True
        return subgoal_reached(self.candidates, self._cands, d.index, (float(pos[0]), float(pos[1])))

    def _decide(self, pos: np.ndarray, vel: np.ndarray, enemies: EnemyState, seeing: np.ndarray, enemy_vel: np.ndarray) -> None:
        cfg, cc = self.cfg, self.candidates
        union = None
        if cc.generator == "paper":  # the paper's mask tests the ray-cast FoV union, as in 2D
            ray_edges = np.concatenate([self.obstacles.edges.reshape(-1, 2, 2), self.wall_edges])
            union = visibility_union(visibility_polygons(enemies, ray_edges, cfg.n_rays))
        cands = make_candidates(
            cc, pos, self.goal, self.obstacles, self.obstacle_centroids, union, cfg.agent_radius, enemies, enemy_vel,
            cfg.bounds,
        )  # fmt: skip
        features = candidate_features(
            pos, vel, self.goal, cands, enemies, self.obstacles.edges, len(seeing) > 0, cc.features, enemy_vel, cfg.v_ref
        )
        seq, pad = self.history.build(features)
        obs = {"obs": seq, "obs_mask": cands.mask.astype(np.uint8), "pad_mask": pad}
        prev = None if self.decision is None else cands.slot_of(self.decision.candidate_id)
        index = int(self.selector.select(obs, {"prev_action": prev, "action_mask": cands.mask.copy()}))
        if not (0 <= index < cands.count and cands.mask[index]):
            self.invalid_choices += 1  # a selector bug must not steer the robot: the goal is always valid
            index = 0
        self.history.commit(features[index])
        self._cands = cands
        self.decision = Decision(
            index, int(cands.ids[index]), cands.mask.copy(), cands.points[index].copy(), cands.approach[index].copy(),
            len(self.obstacles),
        )  # fmt: skip
        self.periods_since_decision = 0
        self.decision_count += 1


# -------------------------------------------------------------------------------------------------- bridge


class _Latest:
    """The newest payload of one key and its arrival time; written by a Zenoh callback, taken by the loop."""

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
    dropped_cloud, dropped_odom, dropped_goal, dropped_enemies and dropped_enemies_<reason> (the
    :data:`common.wire.REASONS` tag), enemies_widened, enemies_expired, invalid_choices, overruns (timer
    periods that started late by more than a period).
    """

    def __init__(self, cfg: BridgeConfig, session: zenoh.Session, selector: Selector | None = None):
        self.cfg = cfg
        self.session = session
        self.planner = BridgePlanner(cfg, selector)
        self.keys = cfg.keys()
        self.stats: Counter[str] = Counter()
        self._inputs = {name: _Latest() for name in ("cloud", "odom", "goal", "enemies") if self.keys[name]}
        self._cloud_event = threading.Event()
        self._arrival = threading.Event()  # any other input arrived (wakes the cloud/odometry sync)
        self._subscribers = [
            session.declare_subscriber(self.keys[name], self._callback(name, inbox)) for name, inbox in self._inputs.items()
        ]
        self._cmd = session.declare_publisher(
            self.keys["cmd_vel"],
            congestion_control=zenoh.CongestionControl.BLOCK,  # a zero twist must never be dropped
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            express=True,
        )
        # In lockstep the status is the acknowledgement a simulator waits for: it must not be dropped.
        status_congestion = zenoh.CongestionControl.BLOCK if cfg.trigger == "cloud" else zenoh.CongestionControl.DROP
        self._status = (
            session.declare_publisher(self.keys["status"], congestion_control=status_congestion)
            if self.keys["status"]
            else None
        )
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

    def _callback(self, name: str, inbox: _Latest):
        def on_sample(sample: zenoh.Sample) -> None:
            inbox.put(sample.payload.to_bytes())
            (self._cloud_event if name == "cloud" else self._arrival).set()

        return on_sample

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
            x, y, _ = ros_msgs.decode_pose_stamped(item[0])
        except ValueError as exc:
            self.stats["dropped_goal"] += 1
            log.warning("bridge: dropped a goal message: %s", exc)
            return
        self.stats["goals"] += 1
        x, y, _ = compose(self.cfg.odom_to_map, (x, y, 0.0))
        if self.planner.set_goal((x, y)):
            log.info("bridge: new goal (%.2f, %.2f)", x, y)

    def _take_odometry(self) -> None:
        item = self._inputs["odom"].take()
        if item is None:
            return
        try:
            msg = ros_msgs.decode_odometry(item[0])
            pose = ros_msgs.odometry_pose(msg)
        except ValueError as exc:
            self.stats["dropped_odom"] += 1
            log.warning("bridge: dropped an odometry message: %s", exc)
            return
        self.stats["odoms"] += 1
        self.pose = odometry_in_map(pose, self.cfg.odom_to_map)
        self.pose_stamp = ros_msgs.stamp_seconds(msg)
        self._pose_rx = item[1]

    def _take_enemies(self) -> None:
        cfg = self.cfg
        item = self._inputs["enemies"].take() if "enemies" in self._inputs else None
        if item is not None:
            try:
                report = enemies_in_map(decode_enemies(item[0], **enemy_defaults(cfg)), cfg.odom_to_map)
            except WireError as exc:
                self.stats["dropped_enemies"] += 1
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
            points = ros_msgs.pointcloud_xyz(cloud)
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
    def _publish(self, command: Command) -> None:
        self._cmd.put(ros_msgs.twist_cdr(command.v, command.omega))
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
        self._status.put(msgpack.packb(status, use_bin_type=True))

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
        for entity in [*self._subscribers, self._cmd, *([self._status] if self._status else [])]:
            entity.undeclare()
