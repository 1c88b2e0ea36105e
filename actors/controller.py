"""The low-level potential-field controller (paper section IV, eq. F_tot):

    F_tot = w_d F_des + w_o F_obs + w_e F_enemy + w_a F_ant + w_s F_esc

F_des attracts to the subgoal; F_obs repels from obstacle surfaces and walls; F_enemy pushes out of the FoV of
enemies that see the agent now; F_ant pushes out of the FoVs enemies are predicted to have over a short
horizon (the union of predicted FoVs, tested per predicted enemy so the push has a direction); F_esc breaks
local minima with a tangential push once progress stalls. The world integrates F_tot as the command u:
v <- sat_vmax(beta v + (1 - beta) u). Works on plain arrays so the 3D bridge reuses it unchanged.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from common.config import ControllerConfig
from common.geometry import EnemyState, Obstacles, seen_by


def _unit(v: np.ndarray) -> np.ndarray:
    n = math.hypot(v[0], v[1])
    return v / n if n > 1e-9 else np.zeros(2)


def _out_of_cone(agent: np.ndarray, pos: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(M, 2) unit directions that leave each enemy's view fastest: sideways off its axis, and away."""
    rel = agent - pos
    axis = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    along = (rel * axis).sum(axis=1, keepdims=True)
    lateral = rel - along * axis
    lat_n = np.hypot(*lateral.T)[:, None]
    # Dead ahead on the axis: pick the left normal, deterministic.
    lateral = np.where(lat_n > 1e-6, lateral / np.maximum(lat_n, 1e-9), np.stack([-axis[:, 1], axis[:, 0]], axis=1))
    away = rel / np.maximum(np.hypot(*rel.T)[:, None], 1e-9)
    d = lateral + 0.5 * away
    return d / np.maximum(np.hypot(*d.T)[:, None], 1e-9)


class PotentialFieldController:
    """Stateful only for stall detection (the escape term); `reset()` at each episode."""

    def __init__(self, cfg: ControllerConfig, v_max: float, agent_radius: float, bounds: tuple[float, float, float, float]):
        self.cfg = cfg
        self.v_max = v_max
        self.agent_radius = agent_radius
        self.bounds = bounds
        self.reset()

    def reset(self) -> None:
        self._recent: deque[np.ndarray] = deque(maxlen=self.cfg.stuck_window)
        self._escape_left = 0
        self._escape_side = 1.0

    def attraction(self, pos: np.ndarray, target: np.ndarray) -> np.ndarray:
        """F_des: toward the target at twice the speed cap (smoothing beta = 0.9 makes the response slow),
        fading within 1 m so the agent settles instead of overshooting."""
        d = target - pos
        return _unit(d) * 2.0 * self.v_max * min(1.0, math.hypot(*d))

    def obstacle_repulsion(self, pos: np.ndarray, obstacles: Obstacles) -> np.ndarray:
        """F_obs: (1/s - 1/d0)/s^2 from each obstacle surface and wall within d0 of the agent's surface."""
        cfg = self.cfg
        d0 = cfg.obstacle_influence
        r = self.agent_radius
        x0, y0, x1, y1 = self.bounds
        near, dist = obstacles.near(pos, d0 + r)
        # Walls as nearest points too.
        walls = np.array([[x0, pos[1]], [x1, pos[1]], [pos[0], y0], [pos[0], y1]])
        wall_d = np.array([pos[0] - x0, x1 - pos[0], pos[1] - y0, y1 - pos[1]])
        keep = wall_d < d0 + r
        near = np.vstack([near, walls[keep]])
        dist = np.concatenate([dist, wall_d[keep]])
        if not len(dist):
            return np.zeros(2)
        away = pos - near
        norm = np.maximum(np.hypot(*away.T), 1e-9)
        away = away / norm[:, None] * np.sign(dist + 1e-12)[:, None]  # inside an obstacle: push outward
        s = np.maximum(np.abs(dist) - r, 0.05)
        mag = np.minimum(cfg.obstacle_gain * (1.0 / s - 1.0 / d0) / s**2, 8.0 * self.v_max)
        mag = np.where(np.abs(dist) - r < d0, np.maximum(mag, 0.0), 0.0)
        return (away * mag[:, None]).sum(axis=0)

    def enemy_repulsion(self, pos: np.ndarray, enemies: EnemyState, seeing: np.ndarray) -> np.ndarray:
        """F_enemy: out of the view of each enemy that sees the agent now."""
        if len(seeing) == 0:
            return np.zeros(2)
        dirs = _out_of_cone(pos, enemies.pos[seeing], enemies.heading[seeing])
        return self.cfg.enemy_gain * dirs.sum(axis=0)

    def anticipation(self, pos: np.ndarray, enemies: EnemyState, enemy_vel: np.ndarray, occluders: np.ndarray) -> np.ndarray:
        """F_ant: out of every predicted FoV (enemies moved along their velocity) that would contain the agent,
        nearer predictions weighing more."""
        cfg = self.cfg
        if enemies.count == 0 or cfg.horizon_samples == 0:
            return np.zeros(2)
        n = cfg.horizon_samples
        taus = cfg.horizon * np.arange(1, n + 1) / n
        # All predicted poses at once: (n * M) pseudo-enemies.
        pred = EnemyState(
            (enemies.pos[None] + taus[:, None, None] * enemy_vel[None]).reshape(-1, 2),
            np.tile(enemies.heading, n),
            np.tile(enemies.aperture, n),
            enemies.fov_range,
            enemies.ring_range,
        )
        hits = np.flatnonzero(seen_by(pos[None], pred, occluders)[0])
        if len(hits) == 0:
            return np.zeros(2)
        weight = 1.0 - (hits // enemies.count) / (n + 1)
        dirs = _out_of_cone(pos, pred.pos[hits], pred.heading[hits])
        return cfg.ant_gain * (dirs * weight[:, None]).sum(axis=0)

    def escape(self, pos: np.ndarray, f_des: np.ndarray, f_obs: np.ndarray, target: np.ndarray) -> np.ndarray:
        """F_esc: once the agent has moved less than `stuck_progress` over `stuck_window` steps while still
        away from its target, push tangentially (on the side away from the obstacle) for a while."""
        cfg = self.cfg
        self._recent.append(pos.copy())
        far = math.hypot(*(target - pos)) > 1.0
        if (
            self._escape_left == 0
            and far
            and len(self._recent) == self._recent.maxlen
            and math.hypot(*(self._recent[-1] - self._recent[0])) < cfg.stuck_progress
        ):
            self._escape_left = cfg.escape_steps
            tangent = np.array([-f_des[1], f_des[0]])
            self._escape_side = 1.0 if float(tangent @ f_obs) >= 0 else -1.0
            self._recent.clear()
        if self._escape_left == 0:
            return np.zeros(2)
        self._escape_left -= 1
        return self._escape_side * _unit(np.array([-f_des[1], f_des[0]])) * 2.0 * self.v_max

    def force(
        self,
        pos: np.ndarray,
        target: np.ndarray,
        obstacles: Obstacles,
        enemies: EnemyState,
        enemy_vel: np.ndarray,
        seeing: np.ndarray,
    ) -> np.ndarray:
        """F_tot for one low-level step (the command handed to the world's integrator)."""
        cfg = self.cfg
        f_des = self.attraction(pos, target)
        f_obs = self.obstacle_repulsion(pos, obstacles)
        f = cfg.w_des * f_des + cfg.w_obs * f_obs
        f = f + cfg.w_enemy * self.enemy_repulsion(pos, enemies, seeing)
        f = f + cfg.w_ant * self.anticipation(pos, enemies, enemy_vel, obstacles.edges)
        return f + cfg.w_esc * self.escape(pos, f_des, f_obs, target)
