"""The controller's planar force -> a unicycle command (v, omega), and the unicycle model (SPEC section 6).

The paper (section VI-B) maps the potential-field force F to ``v = |F|`` and
``omega = sat_omega_max(wrap(atan2(F_y, F_x) - theta) / dt)``. Here ``v`` is also capped at ``v_max`` (the
speed cap every method shares). ``heading_scaling`` optionally multiplies ``v`` by ``max(cos(dtheta), 0)``,
so a robot facing away from the force turns in place instead of driving off along its old heading; it is
off by default to match the paper and SPEC, and worth turning on for a real robot whose ``omega_max`` is
small next to ``pi / dt``.
"""

from __future__ import annotations

import math

import numpy as np

Pose2D = tuple[float, float, float]


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def force_to_twist(
    force: np.ndarray,
    yaw: float,
    dt: float = 0.25,
    v_max: float = 1.0,
    omega_max: float = 1.5,
    heading_scaling: bool = False,
) -> tuple[float, float]:
    """Planar force ``(Fx, Fy)`` in the map frame + robot heading ``yaw`` -> ``(v, omega)``.

    ``v = min(|F|, v_max)`` (times ``max(cos(dtheta), 0)`` with ``heading_scaling``);
    ``omega = clip(wrap(atan2(Fy, Fx) - yaw) / dt, -omega_max, omega_max)``: the turn that would align the
    heading with the force in one step, saturated. A zero force gives ``(0, 0)`` (no heading to turn to).
    Defaults: dt and v_max from the SPEC's world; omega_max = 1.5 rad/s, a typical small ground robot.
    Raises ValueError for a non-finite force or yaw or non-positive dt, v_max or omega_max.
    """
    fx, fy = (float(f) for f in np.asarray(force, dtype=np.float64).reshape(2))
    if not all(math.isfinite(v) for v in (fx, fy, yaw)):
        raise ValueError(f"force and yaw must be finite, got force=({fx}, {fy}), yaw={yaw}")
    if not (dt > 0.0 and v_max > 0.0 and omega_max > 0.0):
        raise ValueError(f"dt, v_max and omega_max must be positive, got {dt}, {v_max}, {omega_max}")
    magnitude = math.hypot(fx, fy)
    if magnitude == 0.0:
        return 0.0, 0.0
    heading_error = wrap_angle(math.atan2(fy, fx) - yaw)
    v = min(magnitude, v_max)
    if heading_scaling:
        v *= max(math.cos(heading_error), 0.0)
    omega = min(max(heading_error / dt, -omega_max), omega_max)
    return v, omega


def unicycle_step(pose: Pose2D, v: float, omega: float, dt: float) -> Pose2D:
    """Exact unicycle motion over ``dt`` at constant ``(v, omega)`` (an arc, or a line when omega = 0).

    Returns the new ``(x, y, yaw)`` with yaw wrapped to [-pi, pi); for the simulated robot.
    """
    x, y, yaw = pose
    if abs(omega) < 1e-9:
        return x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw), wrap_angle(yaw)
    new_yaw = yaw + omega * dt
    radius = v / omega
    return (
        x + radius * (math.sin(new_yaw) - math.sin(yaw)),
        y - radius * (math.cos(new_yaw) - math.cos(yaw)),
        wrap_angle(new_yaw),
    )
