"""The bridge's core, free of I/O: :class:`BridgePlanner` (perception, decisions and control; tests and
bench/bridge.py call it directly), the subgoal selector it asks (:func:`make_selector`), and the planar frame
transforms from the robot's world frame into the map frame.

One control period: robot-frame points and a map-frame pose -> PolyGen -> persistence filter -> Obstacles
(convex polygons, map frame) -> at a decision: candidates + features + k-step history, exactly as in 2D
(common.candidates, common.features), in the pipeline the checkpoint records (common.pipeline) -> selector:
the 2D DTQN weights ('dtqn') or always the goal ('goal') -> subgoal -> the 2D tracker, unchanged
(HidingTracker.steer, or PotentialFieldController.force in the paper configuration) -> force_to_twist.

Decision rule as in ``actors.env.HavenNavEnv`` (the same ``common.candidates.subgoal_reached``): the high
level re-decides after ``candidates.decision_steps`` control periods, or earlier when the paper's subgoal is
reached; the tracker follows the subgoal every period in between (``common.candidates.tracking_target``:
its approach point, or where the robot is now for the wait candidate). The command is zero until the
persistence filter has seen ``t_pers`` clouds, and at the goal.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Protocol

import numpy as np

from actors.bridge import ros_msgs
from actors.bridge.command import Pose2D, force_to_twist, wrap_angle
from actors.bridge.config import BridgeConfig
from actors.bridge.enemies import EnemyReport, no_enemies
from actors.bridge.polygen import PersistenceFilter, polygen
from actors.controller import PotentialFieldController
from actors.imagination import Imagination
from actors.policies.goal import GoalPolicy
from actors.tracker import HidingTracker
from common.candidates import centroids, make_candidates, subgoal_reached, tracking_target
from common.config import EnvConfig, WorldConfig
from common.features import History, candidate_features, feature_hypotheses, via_hypotheses
from common.geometry import EnemyState, Obstacles, box_edges, seen_by, visibility_polygons, visibility_union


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
        self.pipeline = planner_pipeline(cfg, self.selector)
        self.candidates = self.pipeline.candidates
        self.wall_edges = box_edges(cfg.bounds)
        self._start()
        self._warm_up()
        self._start()

    def _start(self) -> None:
        """Everything a run changes, as before the first cloud."""
        cfg, pipeline = self.cfg, self.pipeline
        self.persistence = PersistenceFilter(cfg.t_pers, cfg.persistence_window, cfg.match_distance, cfg.match_iou)
        self.controller = PotentialFieldController(pipeline.controller, cfg.v_ref, cfg.agent_radius, cfg.bounds)
        self.tracker = HidingTracker(pipeline.hiding) if pipeline.tracker == "hiding" else None
        # The imagined features' enemy draws; their world is the tracker's, with the bridge's enemies and goal.
        self.imagine_rng = np.random.default_rng([cfg.seed, 0x494D4147])
        self.imagine_world = dataclasses.replace(pipeline.world, enemy_speed=cfg.enemy_speed, goal_radius=cfg.goal_radius)
        self.periods = 0
        self.history = History(self.candidates.history, self.candidates.history_mode)
        self.goal: np.ndarray | None = None if cfg.goal is None else np.array(cfg.goal, dtype=float)
        self.obstacles = Obstacles([])
        self.obstacle_centroids = np.zeros((0, 2))
        self.frames = 0
        self.decision_count = 0
        self.invalid_choices = 0
        self.reset_episode()

    def _warm_up(self) -> None:
        """One decision and one tracking period on a made-up scene, forgotten by the ``_start`` that follows.
        A process's first pass through the compiled geometry and the network (numba loading or building its
        cache, torch's first forward) took 347 ms in bench/bridge.py: without this, the robot's first decision."""
        cfg = self.cfg
        x0, y0, x1, y1 = cfg.bounds
        scale = np.array([x1 - x0, y1 - y0])
        square = np.array([[0.45, 0.45], [0.55, 0.45], [0.55, 0.55], [0.45, 0.55]]) * scale + (x0, y0)
        self.obstacles, self.obstacle_centroids = Obstacles([square]), centroids([square])
        self.goal, self.frames = np.array([0.9, 0.9]) * scale + (x0, y0), cfg.t_pers
        enemy = EnemyState(
            np.array([0.8, 0.2])[None] * scale + (x0, y0), np.array([math.pi]),
            np.array([math.radians(cfg.enemy_aperture_deg)]), cfg.enemy_fov_range, cfg.enemy_ring_range,
        )  # fmt: skip
        start = np.array([0.1, 0.1]) * scale + (x0, y0)
        self.act(ros_msgs.OdometryPose(float(start[0]), float(start[1]), 0.0, 0.0, 0.0), EnemyReport(enemy, np.array([[-cfg.enemy_speed, 0.0]]), False))

    def reset_episode(self) -> None:
        """Start a new run to the goal: history, hysteresis, subgoal and stall detection are cleared (the
        obstacle map is kept: the world did not change)."""
        self.history.reset()
        self.selector.reset()
        self.controller.reset()
        self.decision: Decision | None = None
        self.periods_since_decision = 0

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
        target = tracking_target(self.decision.candidate_id, self.decision.approach, pos)
        if self.tracker is not None:
            world = self.pipeline.world
            force = self.tracker.steer(world, self.obstacles, self.periods, pos, vel, target, state, report.velocity)
        else:
            force = self.controller.force(pos, target, self.obstacles, state, report.velocity, seeing, self._cover())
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
        imagined = None
        if cc.features == "imagined":  # perceived obstacles change every frame: a new imagination each decision
            imagination = Imagination(self.pipeline.hiding, self.imagine_world, self.obstacles, cc.imagine_steps,
                                      cc.imagine_draws, self.imagine_rng)  # fmt: skip
            imagined = imagination(cands, pos, vel, self.goal, enemies, enemy_vel, cc.decision_steps)
        features = candidate_features(
            pos, vel, self.goal, cands, enemies, self.obstacles, len(seeing) > 0, cc.features, enemy_vel, cfg.v_ref,
            feature_hypotheses(tuple(cc.feature_heading_spread), self.pipeline.world.enemy_turn_std, cfg.period),
            cc.decision_steps * cfg.period, via_hypotheses(self.pipeline.world.enemy_turn_std, cfg.period), imagined,
        )  # fmt: skip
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
