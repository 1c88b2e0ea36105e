"""The bridge's configuration: :class:`BridgeConfig` (key names, timing, perception, limits, selector) and the
Zenoh key names it derives (:func:`ros_topic_key`, :func:`validate_key`)."""

from __future__ import annotations

import dataclasses
import math

import zenoh

from actors.bridge.polygen import PolyGenConfig
from actors.bridge.ros2_config import Ros2Config
from common.config import TRACKERS, CandidateConfig, ControllerConfig, TrackerConfig, WorldConfig

_WORLD = WorldConfig()
_FORBIDDEN_KEY_CHARS = set("*$?#@ ")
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
    topics below to form their Zenoh keys ('' or '/' = none). Zenoh transport only (rclpy: ``ros2.namespace``)."""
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
    """Zenoh key (used verbatim, not a ROS topic) of the msgpack enemies message; '' = no enemies. Zenoh
    transport only (rclpy: ``ros2.enemies_topic``, a PoseArray)."""
    status_key: str = "haven/bridge/status"
    """Zenoh key (verbatim) where the bridge publishes a msgpack status after each control period's twist;
    its ``cloud_stamp`` tells a lockstep simulator which cloud the twist answers. '' = none. Zenoh transport
    only (rclpy: ``ros2.status_topic``)."""
    ros2: Ros2Config = dataclasses.field(default_factory=Ros2Config)
    """The rclpy transport (``--transport rclpy``): node name and namespace, DDS domain, enemies and status
    topics, QoS."""
    world_frame: str = ""
    """header.frame_id the odometry, goal and (PoseArray) enemies must carry, e.g. 'odom'; a message in another
    frame is dropped and counted. '' = not checked."""
    cloud_frame: str = ""
    """header.frame_id the point clouds must carry (the frame ``cloud_offset`` places), e.g. 'base_link' or
    'velodyne'; a cloud in another frame is dropped and counted. '' = not checked."""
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
    seed: int = 0
    """Seeds the one random draw the bridge makes: the enemy futures of the 'imagined' feature schema."""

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
