"""The low-level potential-field controller (paper section IV, eq. F_tot):

    F_tot = w_d F_des + w_o F_obs + w_e F_enemy + w_a F_ant + w_s F_esc

F_des attracts to the subgoal; F_obs repels from obstacle surfaces and walls; F_enemy pushes out of the FoV of
enemies that see the agent now; F_ant pushes out of the FoVs enemies are predicted to have over a short
horizon (the union of predicted FoVs, tested per predicted enemy so the push has a direction); F_esc breaks
local minima with a tangential push once progress stalls. The world integrates F_tot as the command u:
v <- sat_vmax(beta v + (1 - beta) u). Works on plain arrays so the 3D bridge reuses it unchanged.

It runs every low-level step on 2-vectors and a handful of enemies, where each small numpy operation costs
more than the arithmetic, so the terms are computed on plain floats; the public methods return (2,) arrays.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from common.config import ControllerConfig
from common.geometry import EnemyState, Obstacles, sees_point

Vec = tuple[float, float]


def _out_of_cone(ax: float, ay: float, ex: float, ey: float, hx: float, hy: float) -> Vec:
    """Unit direction that leaves the view of an enemy at (ex, ey) facing (hx, hy) fastest, for an agent at
    (ax, ay): sideways off its axis, and away."""
    rx, ry = ax - ex, ay - ey
    along = rx * hx + ry * hy
    lx, ly = rx - along * hx, ry - along * hy
    lat = math.hypot(lx, ly)
    if lat > 1e-6:
        lx, ly = lx / lat, ly / lat
    else:  # dead ahead on the axis: pick the left normal, deterministic
        lx, ly = -hy, hx
    r = max(math.hypot(rx, ry), 1e-9)
    dx, dy = lx + 0.5 * (rx / r), ly + 0.5 * (ry / r)
    n = max(math.hypot(dx, dy), 1e-9)
    return dx / n, dy / n


class PotentialFieldController:
    """Stateful only for stall detection (the escape term); `reset()` at each episode."""

    def __init__(self, cfg: ControllerConfig, v_max: float, agent_radius: float, bounds: tuple[float, float, float, float]):
        self.cfg = cfg
        self.v_max = v_max
        self.agent_radius = agent_radius
        self.bounds = tuple(float(b) for b in bounds)
        self.reset()

    def reset(self) -> None:
        self._recent: deque[Vec] = deque(maxlen=self.cfg.stuck_window)
        self._escape_left = 0
        self._escape_side = 1.0

    @property
    def escaping(self) -> bool:
        """Whether the escape term is on (a local minimum was detected and its push is still running)."""
        return self._escape_left > 0

    # -- the terms on plain floats ---------------------------------------------------------------------
    def _attraction(self, px: float, py: float, tx: float, ty: float) -> Vec:
        dx, dy = tx - px, ty - py
        n = math.hypot(dx, dy)
        if n <= 1e-9:
            return 0.0, 0.0
        fade = min(1.0, n)
        return dx / n * 2.0 * self.v_max * fade, dy / n * 2.0 * self.v_max * fade

    def _obstacle_repulsion(self, px: float, py: float, obstacles: Obstacles, cover: int = -1) -> Vec:
        cfg = self.cfg
        r = self.agent_radius
        x0, y0, x1, y1 = self.bounds
        near = obstacles.near_list(px, py, cfg.obstacle_influence + r)
        # Walls as nearest points too.
        for wx, wy, wd in ((x0, py, px - x0), (x1, py, x1 - px), (px, y0, py - y0), (px, y1, y1 - py)):
            if wd < cfg.obstacle_influence + r:
                near.append((wx, wy, wd, -1))
        fx = fy = 0.0
        cap = 8.0 * self.v_max
        for qx, qy, dist, index in near:
            # The obstacle chosen as cover repels only at short range, so the agent can settle into it.
            d0 = cfg.cover_influence if index == cover >= 0 else cfg.obstacle_influence
            gap = abs(dist) - r
            if gap >= d0:
                continue
            s = max(gap, 0.05)
            mag = max(min(cfg.obstacle_gain * (1.0 / s - 1.0 / d0) / s**2, cap), 0.0)
            ax, ay = px - qx, py - qy
            norm = max(math.hypot(ax, ay), 1e-9)
            side = math.copysign(1.0, dist + 1e-12)  # inside an obstacle: push outward
            fx += ax / norm * side * mag
            fy += ay / norm * side * mag
        return fx, fy

    def _enemy_repulsion(self, px: float, py: float, enemies: EnemyState, seeing: np.ndarray) -> Vec:
        fx = fy = 0.0
        if len(seeing) == 0:
            return 0.0, 0.0
        cos_h, sin_h, _ = enemies.trig
        for i in np.asarray(seeing, dtype=int).tolist():
            ex, ey = enemies.pos[i].tolist()
            dx, dy = _out_of_cone(px, py, ex, ey, cos_h[i], sin_h[i])
            fx += dx
            fy += dy
        return self.cfg.enemy_gain * fx, self.cfg.enemy_gain * fy

    def _anticipation(self, px: float, py: float, enemies: EnemyState, enemy_vel: np.ndarray, obstacles: Obstacles) -> Vec:
        cfg = self.cfg
        n = cfg.horizon_samples
        if enemies.count == 0 or n == 0:
            return 0.0, 0.0
        fov, ring = float(enemies.fov_range), float(enemies.ring_range)
        pos, vel = enemies.pos.tolist(), np.asarray(enemy_vel, dtype=float).tolist()
        cos_h, sin_h, cos_half = enemies.trig
        fx = fy = 0.0
        for k in range(1, n + 1):
            tau = cfg.horizon * k / n
            weight = 1.0 - (k - 1) / (n + 1)  # nearer predictions weigh more
            for m, ((ex, ey), (vx, vy)) in enumerate(zip(pos, vel, strict=True)):
                ex, ey = ex + tau * vx, ey + tau * vy
                if sees_point(ex, ey, cos_h[m], sin_h[m], cos_half[m], fov, ring, px, py, obstacles):
                    dx, dy = _out_of_cone(px, py, ex, ey, cos_h[m], sin_h[m])
                    fx += dx * weight
                    fy += dy * weight
        return cfg.ant_gain * fx, cfg.ant_gain * fy

    def _escape(self, px: float, py: float, f_des: Vec, f_obs: Vec, tx: float, ty: float) -> Vec:
        cfg = self.cfg
        self._recent.append((px, py))
        far = math.hypot(tx - px, ty - py) > 1.0
        tangent = (-f_des[1], f_des[0])
        if self._escape_left == 0 and far and len(self._recent) == self._recent.maxlen:
            (sx, sy), (ex, ey) = self._recent[0], self._recent[-1]
            if math.hypot(ex - sx, ey - sy) < cfg.stuck_progress:
                self._escape_left = cfg.escape_steps
                self._escape_side = 1.0 if tangent[0] * f_obs[0] + tangent[1] * f_obs[1] >= 0 else -1.0
                self._recent.clear()
        if self._escape_left == 0:
            return 0.0, 0.0
        self._escape_left -= 1
        n = math.hypot(*tangent)
        if n <= 1e-9:
            return 0.0, 0.0
        side = self._escape_side
        return side * (tangent[0] / n) * 2.0 * self.v_max, side * (tangent[1] / n) * 2.0 * self.v_max

    # -- public API ---------------------------------------------------------------------------------------
    def attraction(self, pos: np.ndarray, target: np.ndarray) -> np.ndarray:
        """F_des: toward the target at twice the speed cap (smoothing beta = 0.9 makes the response slow),
        fading within 1 m so the agent settles instead of overshooting."""
        return np.array(self._attraction(float(pos[0]), float(pos[1]), float(target[0]), float(target[1])))

    def obstacle_repulsion(self, pos: np.ndarray, obstacles: Obstacles, cover: int = -1) -> np.ndarray:
        """F_obs: (1/s - 1/d0)/s^2 from each obstacle surface and wall within d0 of the agent's surface."""
        return np.array(self._obstacle_repulsion(float(pos[0]), float(pos[1]), obstacles, cover))

    def enemy_repulsion(self, pos: np.ndarray, enemies: EnemyState, seeing: np.ndarray) -> np.ndarray:
        """F_enemy: out of the view of each enemy that sees the agent now (`seeing`: their indices)."""
        return np.array(self._enemy_repulsion(float(pos[0]), float(pos[1]), enemies, seeing))

    def anticipation(self, pos: np.ndarray, enemies: EnemyState, enemy_vel: np.ndarray, obstacles: Obstacles) -> np.ndarray:
        """F_ant: out of every predicted FoV (enemies moved along their velocity, `horizon_samples` times over
        `horizon`) that would contain the agent, nearer predictions weighing more."""
        return np.array(self._anticipation(float(pos[0]), float(pos[1]), enemies, enemy_vel, obstacles))

    def escape(self, pos: np.ndarray, f_des: np.ndarray, f_obs: np.ndarray, target: np.ndarray) -> np.ndarray:
        """F_esc: once the agent has moved less than `stuck_progress` over `stuck_window` steps while still
        away from its target, push tangentially (on the side away from the obstacle) for a while."""
        return np.array(
            self._escape(
                float(pos[0]), float(pos[1]), (float(f_des[0]), float(f_des[1])), (float(f_obs[0]), float(f_obs[1])),
                float(target[0]), float(target[1]),
            )
        )  # fmt: skip

    def force(
        self,
        pos: np.ndarray,
        target: np.ndarray,
        obstacles: Obstacles,
        enemies: EnemyState,
        enemy_vel: np.ndarray,
        seeing: np.ndarray,
        cover: int = -1,
    ) -> np.ndarray:
        """F_tot for one low-level step (the command handed to the world's integrator).

        `cover`: index of the obstacle whose approach point is the target (-1: none). Its repulsion reaches
        only `cover_influence`, so the agent settles in its cover instead of circling it at arm's length.
        """
        cfg = self.cfg
        px, py = float(pos[0]), float(pos[1])
        tx, ty = float(target[0]), float(target[1])
        f_des = self._attraction(px, py, tx, ty)
        f_obs = self._obstacle_repulsion(px, py, obstacles, cover)
        f_enemy = self._enemy_repulsion(px, py, enemies, seeing)
        f_ant = self._anticipation(px, py, enemies, enemy_vel, obstacles)
        f_esc = self._escape(px, py, f_des, f_obs, tx, ty)
        w_des, w_obs, w_enemy, w_ant, w_esc = cfg.w_des, cfg.w_obs, cfg.w_enemy, cfg.w_ant, cfg.w_esc
        return np.array(
            (
                w_des * f_des[0] + w_obs * f_obs[0] + w_enemy * f_enemy[0] + w_ant * f_ant[0] + w_esc * f_esc[0],
                w_des * f_des[1] + w_obs * f_obs[1] + w_enemy * f_enemy[1] + w_ant * f_ant[1] + w_esc * f_esc[1],
            )
        )
