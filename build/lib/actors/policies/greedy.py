"""Visibility-Aware Greedy, paper section V-C: sample headings, look one step ahead, take the cheapest.

For each of N headings spread over the full circle, the look-ahead point p + v_max * lookahead * (cos, sin)
costs

    |p_i - goal|  +  w_clearance * max(0, 1 - gap_i / safe_gap)  +  w_exposure * [p_i in the current FoV union]

where gap_i is the smallest clearance between the agent's disc and any obstacle or wall at `n_checks` points
along the way to p_i (one look-ahead point alone could jump a thin corner), and the exposure term is the
paper's binary test against the enemies' current fields of view (`exposure` at time 0, the exact form of the
visibility-polygon union). Headings whose way touches an obstacle are dropped unless all do. The agent then
asks for v_max along the winner through the inverse smoothing.
"""

from __future__ import annotations

import numpy as np

from common.geometry import predicted_seen
from actors.policies._planning import Clearance, Dynamics
from actors.world import World


def greedy_costs(
    lookahead_points: np.ndarray,
    goal: np.ndarray,
    gap: np.ndarray,
    exposed: np.ndarray,
    safe_gap: float,
    w_clearance: float,
    w_exposure: float,
) -> np.ndarray:
    """(N,) cost of each look-ahead point; inf where the way there touches an obstacle (gap < 0)."""
    to_goal = np.hypot(*(goal - lookahead_points).T)
    cost = to_goal + w_clearance * np.maximum(0.0, 1.0 - gap / safe_gap) + w_exposure * exposed
    return np.where(gap < 0, np.inf, cost)


class GreedyPolicy:
    """The one-step visibility-aware greedy baseline; see the module docstring."""

    def __init__(
        self,
        n_headings: int = 36,
        lookahead: float = 2.0,
        n_checks: int = 3,
        safe_gap: float = 0.3,
        w_clearance: float = 1.0,
        w_exposure: float = 1.0,
        command_limit: float = 2.0,
    ):
        """
        Args:
            n_headings: headings sampled evenly over 360 deg.
            lookahead: seconds at v_max to the look-ahead point.
            n_checks: clearance checks spread along the way to each look-ahead point (the last is the point).
            safe_gap: gap (m) between the agent's disc and obstacles below which the clearance penalty grows.
            w_clearance: weight (m of goal distance) of the clearance penalty at contact.
            w_exposure: cost (m of goal distance) of a look-ahead point inside the current FoV union.
            command_limit: |u| bound as a multiple of v_max (see actors.policies._planning).
        """
        if n_headings < 4 or lookahead <= 0 or n_checks < 1 or safe_gap <= 0:
            raise ValueError("need n_headings >= 4, lookahead > 0, n_checks >= 1 and safe_gap > 0")
        self.n_headings = n_headings
        self.lookahead = lookahead
        self.n_checks = n_checks
        self.safe_gap = safe_gap
        self.w_clearance = w_clearance
        self.w_exposure = w_exposure
        self.command_limit = command_limit

    def reset(self, world: World) -> None:
        """Bind to the world's integrator and map; lay out the heading fan."""
        self.dynamics = Dynamics.of(world.cfg, self.command_limit)
        self.clearance = Clearance(world.obstacles, world.cfg.bounds)
        angles = 2 * np.pi * np.arange(self.n_headings) / self.n_headings
        self.directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        length = self.dynamics.v_max * self.lookahead
        fractions = np.arange(1, self.n_checks + 1) / self.n_checks
        self.offsets = length * fractions[None, :, None] * self.directions[:, None, :]  # (N, checks, 2)
        self.radius = world.cfg.agent_radius
        self.reach = length + self.radius + self.safe_gap

    def command(self, world: World) -> np.ndarray:
        """The command toward the cheapest look-ahead point at v_max."""
        pos = world.position
        way = pos + self.offsets
        gap = self.clearance(way, pos, self.reach).min(axis=1) - self.radius
        ends = way[:, -1]
        seen = predicted_seen(ends[:, None], np.zeros(1), world.enemies, world.enemy_velocity, world.obstacle_edges)[:, 0]
        cost = greedy_costs(ends, world.goal, gap, seen, self.safe_gap, self.w_clearance, self.w_exposure)
        if not np.isfinite(cost).any():  # every way touches something: take the most open one
            cost = -gap
        best = int(np.argmin(cost))
        return self.dynamics.command(self.dynamics.v_max * self.directions[best], world.velocity)
