"""Candidate subgoals, their masks, the 16-D feature schema and the k-step history (SPEC section 2).

Pure functions of what the robot knows (its pose, the goal, obstacle polygons, enemy states), shared by the
2D actors and the 3D bridge so both feed the DTQN the same numbers.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from common.config import CandidateConfig
from common.geometry import EnemyState, Obstacles, points_in, seen_by

FEATURE_NAMES = (
    "x", "y", "vx", "vy", "gx-x", "gy-y", "d_goal", "cx", "cy", "cx-x", "cy-y", "d_cand",
    "n_enemy", "d_min_enemy", "n_vis", "seen",
)  # fmt: skip
N_FEATURES = len(FEATURE_NAMES)
#: d_min_enemy when there are no enemies: farther than anything in the 20 x 20 m workspace.
NO_ENEMY_DISTANCE = 30.0


@dataclass(frozen=True)
class Candidates:
    """Up to C candidate subgoals: slot 0 is the goal, then obstacles nearest first, then padding."""

    points: np.ndarray
    """(C, 2) obstacle centroid (the goal for slot 0); zeros in padded slots."""
    approach: np.ndarray
    """(C, 2) where visibility is tested and where arrival counts: boundary point nearest the agent, pushed
    out by agent radius + margin (the goal itself for the goal)."""
    mask: np.ndarray
    """(C,) bool: valid to choose."""
    obstacle: np.ndarray
    """(C,) index of the obstacle behind each slot, -1 for the goal and padding."""

    @property
    def count(self) -> int:
        return len(self.mask)


def centroids(polygons: list[np.ndarray]) -> np.ndarray:
    """Area centroids of simple polygons (shoelace), (N, 2)."""
    out = np.zeros((len(polygons), 2))
    for i, poly in enumerate(polygons):
        x, y = poly[:, 0], poly[:, 1]
        xn, yn = np.roll(x, -1), np.roll(y, -1)
        c = x * yn - xn * y
        area = c.sum() / 2
        out[i] = ((x + xn) * c).sum() / (6 * area), ((y + yn) * c).sum() / (6 * area)
    return out


def make_candidates(
    agent_pos: np.ndarray,
    goal: np.ndarray,
    obstacles: Obstacles,
    obstacle_centroids: np.ndarray,
    visible_region,
    cfg: CandidateConfig,
    agent_radius: float,
) -> Candidates:
    """Candidates and their validity mask by SPEC section 2's rules.

    Masked: an obstacle candidate closer than `min_distance` to the agent, one farther from the agent than
    the goal is, a near-duplicate of an earlier valid candidate, one whose approach point lies in the union
    of current enemy visibility polygons (`visible_region`: that union as a shapely geometry, or the
    polygons themselves, see `points_in`). The goal is never masked, so there is always a valid action.

    Also masked: a candidate already reached (within `subgoal_reached` of its centroid or `approach_reached`
    of its approach point). Beside a large obstacle the centroid can be more than `min_distance` away while
    the approach point is where the agent stands; choosing it would end the decision after one step and pay
    the subgoal bonus for standing still, over and over.
    """
    C = cfg.max_candidates
    points = np.zeros((C, 2))
    approach = np.zeros((C, 2))
    mask = np.zeros(C, dtype=bool)
    owner = np.full(C, -1)
    points[0] = approach[0] = goal
    mask[0] = True
    d_goal = float(np.hypot(*(goal - agent_pos)))
    if len(obstacles):
        d_cent = np.hypot(*(obstacle_centroids - agent_pos).T)
        order = np.argsort(d_cent, kind="stable")[: C - 1]
        nearest, dist = obstacles.nearest(agent_pos)
        nearest, dist = nearest[0, order], dist[0, order]
        out = agent_pos - nearest
        out /= np.maximum(np.hypot(*out.T), 1e-9)[:, None]
        n = len(order)
        points[1 : n + 1] = obstacle_centroids[order]
        approach[1 : n + 1] = nearest + out * (agent_radius + cfg.approach_margin)
        owner[1 : n + 1] = order
        d = d_cent[order]
        d_approach = np.hypot(*(approach[1 : n + 1] - agent_pos).T)
        valid = (d >= cfg.min_distance) & (d <= d_goal)
        valid &= (d > cfg.subgoal_reached) & (d_approach > cfg.approach_reached)
        valid &= ~points_in(visible_region, approach[1 : n + 1])
        kept = [tuple(points[0].tolist())]
        for i, (x, y) in enumerate(points[1 : n + 1].tolist(), start=1):
            if valid[i - 1] and all(math.hypot(x - kx, y - ky) >= cfg.duplicate_distance for kx, ky in kept):
                mask[i] = True
                kept.append((x, y))
    return Candidates(points, approach, mask, owner)


def candidate_features(
    agent_pos: np.ndarray,
    agent_vel: np.ndarray,
    goal: np.ndarray,
    cands: Candidates,
    enemies: EnemyState,
    occluders: Obstacles | np.ndarray,
    seen: bool,
) -> np.ndarray:
    """(C, 16) float32 features in the SPEC's order; padded slots are zeros.

    n_vis and d_min_enemy are measured at each candidate's approach point (SPEC section 2): a centroid lies
    inside its own obstacle, so nothing ever sees it. `occluders` are the obstacles (an `Obstacles`, or their
    edges (E, 2, 2), see `seen_by`).
    """
    C = cands.count
    f = np.zeros((C, N_FEATURES), dtype=np.float64)
    present = cands.mask | (np.arange(C) == 0) | (cands.obstacle >= 0)
    g = goal - agent_pos
    f[:, 0:2] = agent_pos
    f[:, 2:4] = agent_vel
    f[:, 4:6] = g
    f[:, 6] = np.hypot(*g)
    f[:, 7:9] = cands.points
    rel = cands.points - agent_pos
    f[:, 9:11] = rel
    f[:, 11] = np.hypot(*rel.T)
    f[:, 12] = enemies.count
    if enemies.count:
        diff = cands.approach[:, None, :] - enemies.pos[None]
        f[:, 13] = np.hypot(diff[..., 0], diff[..., 1]).min(axis=1)
        f[:, 14] = seen_by(cands.approach, enemies, occluders).sum(axis=1)
    else:
        f[:, 13] = NO_ENEMY_DISTANCE
    f[:, 15] = float(seen)
    f[~present] = 0.0
    return f.astype(np.float32)


class History:
    """The k-step sequences X_t^i the DTQN reads (SPEC section 2).

    mode 'chosen': [f^chosen_{t-k+1}, ..., f^chosen_{t-1}, f_t^i], the features of the subgoals chosen at
    the last k-1 decisions (as they were when chosen), front-padded with zeros and a padding mask.
    mode 'tile': f_t^i repeated k times (the paper's literal text), no padding.
    """

    def __init__(self, k: int, mode: str = "chosen"):
        if k < 1:
            raise ValueError(f"history length k must be >= 1, got {k}")
        if mode not in ("chosen", "tile"):
            raise ValueError(f"history_mode must be 'chosen' or 'tile', got {mode!r}")
        self.k = k
        self.mode = mode
        self._chosen: deque[np.ndarray] = deque(maxlen=max(k - 1, 0))

    def reset(self) -> None:
        self._chosen.clear()

    def build(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C, k, F) sequences and the (k,) padding mask (1 = real) for this decision's candidates."""
        C, F = features.shape
        seq = np.zeros((C, self.k, F), dtype=np.float32)
        pad = np.zeros(self.k, dtype=np.uint8)
        if self.mode == "tile":
            seq[:] = features[:, None, :]
            pad[:] = 1
            return seq, pad
        past = list(self._chosen)
        start = self.k - 1 - len(past)
        for j, f in enumerate(past):
            seq[:, start + j] = f
        seq[:, -1] = features
        pad[start:] = 1
        return seq, pad

    def commit(self, chosen_features: np.ndarray) -> None:
        """Remember the chosen candidate's features for the next decisions."""
        if self.k > 1:
            self._chosen.append(np.asarray(chosen_features, dtype=np.float32).copy())
