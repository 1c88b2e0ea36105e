"""Candidate subgoals and their masks: the paper's generator and the default's cover generator (SPEC sections 2
and 7), and the rules for where the tracker drives and when a subgoal counts as reached.

Pure functions of what the robot knows (its pose, the goal, obstacle polygons, enemy states), shared by the
2D env and the 3D bridge so both offer the DTQN the same choices.

- `paper` (`obstacle_candidates`): obstacle centroids plus the goal, nearest first, with SPEC section 2's
  masks; the agent drives to each obstacle's approach point and a decision ends when the subgoal is reached.
  With `wait`, also a wait candidate: for H steps the agent holds where it is, moving only to leave a cone.
- `cover` (`cover_candidates`): the goal; for each of the nearest obstacles, the point around it (pushed out
  by the disc and a margin) that current and predicted enemies see least, on the shortest detour; and a ring
  of free-space points around the agent. Masked: a point in the current FoV union (the paper's p not in
  FoV(E)), in or against an obstacle, outside the walls, on a long detour, or a near-duplicate. A decision
  always lasts H steps (choosing the point the agent stands on means: wait there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.config import CandidateConfig
from common.geometry import EnemyState, Obstacles, points_in, predicted_seen, seen_by

GENERATORS = ("cover", "paper")
#: Identities of candidates across decisions (slots are re-sorted at every decision, identities are not).
GOAL_ID, OBSTACLE_ID, WAIT_ID, RING_ID = 0, 1, 999, 1000


@dataclass(frozen=True)
class Candidates:
    """Up to C candidate subgoals: slot 0 is the goal, then the generator's candidates, then padding."""

    points: np.ndarray
    """(C, 2) the candidate as the features see it: an obstacle centroid (paper) or the point itself (cover);
    the goal for slot 0; zeros in padded slots."""
    approach: np.ndarray
    """(C, 2) where the agent drives, where visibility is tested and where arrival counts: for the paper's
    obstacle candidates the boundary point nearest the agent pushed out by agent radius + margin."""
    mask: np.ndarray
    """(C,) bool: valid to choose."""
    obstacle: np.ndarray
    """(C,) index of the obstacle behind each slot (the one to take cover at), -1 for other slots."""
    ids: np.ndarray
    """(C,) identity of each slot's candidate, stable across decisions: GOAL_ID, OBSTACLE_ID + obstacle
    index, WAIT_ID, RING_ID + ring direction; -1 for padding. The hysteresis bonus follows identities."""

    @property
    def count(self) -> int:
        return len(self.mask)

    def slot_of(self, candidate_id: int | None) -> int | None:
        """The slot that holds `candidate_id` now, if it is still offered and valid."""
        if candidate_id is None or candidate_id < 0:
            return None
        hits = np.flatnonzero((self.ids == candidate_id) & self.mask)
        return int(hits[0]) if len(hits) else None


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


def subgoal_reached(cfg: CandidateConfig, cands: Candidates, slot: int, position: tuple[float, float]) -> bool:
    """Whether the subgoal in `slot` is reached at `position`: the one rule of the env and the bridge.

    paper: within `subgoal_reached` of an obstacle's centroid or `approach_reached` of its approach point (the
    goal is never a subgoal to reach: reaching it ends the episode; waiting lasts H steps). cover: never;
    decisions last H steps.
    """
    if cfg.generator != "paper" or slot == 0 or cands.ids[slot] == WAIT_ID:
        return False
    x, y = position
    cx, cy = cands.points[slot].tolist()
    ax, ay = cands.approach[slot].tolist()
    return math.hypot(x - cx, y - cy) <= cfg.subgoal_reached or math.hypot(x - ax, y - ay) <= cfg.approach_reached


def tracking_target(candidate_id: int, approach: np.ndarray, position) -> np.ndarray:
    """Where the low-level tracker drives this step, the one rule of the env and the bridge: the candidate's
    approach point, or for the wait candidate wherever the agent is now (the hiding tracker then holds still
    unless a cone comes). `position` may be plain floats: it becomes an array only for a wait, so the
    per-step call costs the other candidates nothing."""
    return np.asarray(position, dtype=float) if candidate_id == WAIT_ID else approach


def make_candidates(
    cfg: CandidateConfig,
    agent_pos: np.ndarray,
    goal: np.ndarray,
    obstacles: Obstacles,
    obstacle_centroids: np.ndarray,
    visible_region,
    agent_radius: float,
    enemies: EnemyState | None = None,
    enemy_velocity: np.ndarray | None = None,
    bounds: tuple[float, float, float, float] | None = None,
) -> Candidates:
    """The candidates of `cfg.generator` (see the module docstring). The paper generator masks with
    `visible_region` (see `points_in`); the cover generator ignores it (None will do) and needs the enemies,
    their velocities and the workspace bounds."""
    if cfg.generator == "paper":
        return obstacle_candidates(agent_pos, goal, obstacles, obstacle_centroids, visible_region, cfg, agent_radius)
    if cfg.generator == "cover":
        if cfg.wait:
            raise ValueError("the wait candidate is an option of the paper generator, not of the cover generator")
        if enemies is None or enemy_velocity is None or bounds is None:
            raise ValueError("the cover generator needs enemies, enemy_velocity and bounds")
        return cover_candidates(agent_pos, goal, obstacles, enemies, enemy_velocity, bounds, cfg, agent_radius)
    raise ValueError(f"unknown candidate generator {cfg.generator!r}; known: {', '.join(GENERATORS)}")


def obstacle_candidates(
    agent_pos: np.ndarray,
    goal: np.ndarray,
    obstacles: Obstacles,
    obstacle_centroids: np.ndarray,
    visible_region,
    cfg: CandidateConfig,
    agent_radius: float,
) -> Candidates:
    """The paper's candidates and their validity mask by SPEC section 2's rules, with `cfg.wait` a wait
    candidate in slot 1 (the agent's position, masked when it lies in `visible_region`).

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
    ids = np.full(C, -1)
    points[0] = approach[0] = goal
    mask[0] = True
    ids[0] = GOAL_ID
    d_goal = float(np.hypot(*(goal - agent_pos)))
    first = 1
    if cfg.wait:
        if C < 2:
            raise ValueError(f"max_candidates ({C}) must leave room for the goal and the wait candidate")
        points[1] = approach[1] = agent_pos
        ids[1] = WAIT_ID
        mask[1] = not points_in(visible_region, np.asarray(agent_pos, dtype=float)[None])[0]
        first = 2
    if len(obstacles):
        d_cent = np.hypot(*(obstacle_centroids - agent_pos).T)
        order = np.argsort(d_cent, kind="stable")[: C - first]
        nearest, dist = obstacles.nearest(agent_pos)
        nearest, dist = nearest[0, order], dist[0, order]
        out = agent_pos - nearest
        out /= np.maximum(np.hypot(*out.T), 1e-9)[:, None]
        slots = slice(first, first + len(order))
        points[slots] = obstacle_centroids[order]
        approach[slots] = nearest + out * (agent_radius + cfg.approach_margin)
        owner[slots] = order
        ids[slots] = OBSTACLE_ID + order
        d = d_cent[order]
        d_approach = np.hypot(*(approach[slots] - agent_pos).T)
        valid = (d >= cfg.min_distance) & (d <= d_goal)
        valid &= (d > cfg.subgoal_reached) & (d_approach > cfg.approach_reached)
        valid &= ~points_in(visible_region, approach[slots])
        _mask_duplicates(mask, points, valid, first, cfg.duplicate_distance)
    return Candidates(points, approach, mask, owner, ids)


def _mask_duplicates(mask: np.ndarray, points: np.ndarray, valid: np.ndarray, first: int, min_gap: float) -> None:
    """Set mask[first + i] for each valid point i that keeps `min_gap` from every earlier kept point."""
    kept = [tuple(p) for p in points[:first][mask[:first]].tolist()]
    for i, (x, y) in enumerate(points[first : first + len(valid)].tolist()):
        if valid[i] and all(math.hypot(x - kx, y - ky) >= min_gap for kx, ky in kept):
            mask[first + i] = True
            kept.append((x, y))


def cover_candidates(
    agent_pos: np.ndarray,
    goal: np.ndarray,
    obstacles: Obstacles,
    enemies: EnemyState,
    enemy_velocity: np.ndarray,
    bounds: tuple[float, float, float, float],
    cfg: CandidateConfig,
    agent_radius: float,
) -> Candidates:
    """The default's candidates (see the module docstring): slot 0 the goal, then up to
    C - 1 - ring_points obstacle cover points (nearest obstacle first), then the ring. The FoV mask tests
    each point's line of sight exactly (`seen_by`), not against ray-cast visibility polygons."""
    C = cfg.max_candidates
    n_ring = cfg.ring_points
    n_cover = C - 1 - n_ring
    if n_cover < 0:
        raise ValueError(f"max_candidates ({C}) must leave room for the goal and {n_ring} ring points")
    agent_pos = np.asarray(agent_pos, dtype=float)
    goal = np.asarray(goal, dtype=float)
    points = np.zeros((C, 2))
    mask = np.zeros(C, dtype=bool)
    owner = np.full(C, -1)
    ids = np.full(C, -1)
    points[0] = goal
    mask[0] = True
    ids[0] = GOAL_ID
    d_goal = float(np.hypot(*(goal - agent_pos)))
    x0, y0, x1, y1 = bounds
    clear = agent_radius + cfg.cover_margin
    times = np.asarray(cfg.cover_times, dtype=float)

    def fits(p: np.ndarray) -> np.ndarray:
        inside = (p[:, 0] >= x0 + clear) & (p[:, 0] <= x1 - clear) & (p[:, 1] >= y0 + clear) & (p[:, 1] <= y1 - clear)
        return inside & (obstacles.signed_distance(p) >= clear - 1e-6) if len(obstacles) else inside

    def detour(p: np.ndarray) -> np.ndarray:
        return np.hypot(*(p - agent_pos).T) + np.hypot(*(goal - p).T) - d_goal

    n = 0
    if n_cover and len(obstacles):
        _, surface = obstacles.nearest(agent_pos)
        order = np.argsort(surface[0], kind="stable")
        order = order[surface[0][order] <= cfg.cover_range][:n_cover]
        n = len(order)
        if n:
            rings = obstacles.around(cfg.cover_angles, clear)[order]  # (n, A, 2)
            flat = rings.reshape(-1, 2)
            seen = predicted_seen(
                np.repeat(flat[:, None], len(times), axis=1), times, enemies, enemy_velocity, obstacles.edges
            ).mean(axis=1)
            ok = fits(flat)
            score = np.where(ok, seen + cfg.cover_detour_weight * detour(flat), np.inf).reshape(n, -1)
            best = score.argmin(axis=1)
            points[1 : n + 1] = rings[np.arange(n), best]
            owner[1 : n + 1] = order
            ids[1 : n + 1] = OBSTACLE_ID + order
    ring_start = 1 + n
    angles = 2 * np.pi * np.arange(n_ring) / max(n_ring, 1)
    ring = agent_pos + cfg.ring_radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    points[ring_start : ring_start + n_ring] = ring
    ids[ring_start : ring_start + n_ring] = RING_ID + np.arange(n_ring)
    offered = points[1 : ring_start + n_ring]
    valid = fits(offered) & (detour(offered) <= cfg.max_detour) & ~seen_by(offered, enemies, obstacles).any(axis=1)
    _mask_duplicates(mask, points, valid, 1, cfg.duplicate_distance)
    return Candidates(points, points.copy(), mask, owner, ids)
