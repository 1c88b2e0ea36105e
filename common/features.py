"""Per-candidate feature schemas and the k-step history (SPEC sections 2 and 7).

- `paper`: the SPEC's 16-D schema, exactly as section 2 writes it.
- `exposure` (an earlier default): those 16, then five that see what decides exposure (the paper's are blind to
  it: n_vis is 0 for every candidate the FoV mask lets through, and no enemy heading or velocity enters):
  `path_seen`, the mean chance over the next `FEATURE_TIMES` that the agent, going straight to the candidate
  at the speed cap, is seen (only the times still under way), with the enemies moved along the hiding
  tracker's heading hypotheses (`CandidateConfig.feature_heading_spread`; without them, at constant
  velocity, the share of those times seen); `stay_seen`, the same for the candidate's own point at every
  one of those times (how good a cover it is); `cone_margin`, the distance from the candidate to the nearest enemy sector (negative inside one);
  `enemy_facing`, the cosine between the nearest enemy's heading and its direction to the candidate;
  `d_cand_goal`, the candidate's distance to the goal.
- `lookahead` (the previous default): the exposure schema, then two that price the whole route the way the rollout oracle does
  (docs/method.md): `via_seen`, the expected seconds seen within the next `VIA_TIMES` going straight toward the
  candidate at the speed cap for one decision period (or until there), then straight to the goal, with the
  enemies on the heading hypotheses `VIA_SPREAD`; `via_time`, that route's time to the goal (s).
- `imagined` (the default): the lookahead schema's names, with via_seen and via_time priced on the route the hiding tracker
  itself would take (one decision period at the candidate, then at the goal; `CandidateConfig.imagine_steps`
  simulated, straight on after) against `CandidateConfig.imagine_draws` draws of the enemies' own dynamics
  (actors/imagination.py makes both: an `Imagined`); what the rollout oracle knows of the world, without
  the simulator (docs/method.md).
- `detour`: the lookahead schema with the route's second leg around the obstacles (the shortest path that
  keeps `DETOUR_CLEARANCE` off their corners) instead of through them, where a straight line is hidden and
  short for nothing.

Pure functions of what the robot knows (its pose, the goal, obstacle polygons, enemy states), shared by the
2D actors and the 3D bridge so both feed the DTQN the same numbers; the imagined schema's routes and enemy
futures come in from actors/imagination.py, priced here.
"""

from __future__ import annotations

import functools
from collections import deque
from dataclasses import dataclass

import numpy as np

from common.candidates import Candidates
from common.geometry import EnemyState, HeadingHypotheses, Obstacles, predicted_seen, seen_by, seen_by_tracks

FEATURE_NAMES = (
    "x", "y", "vx", "vy", "gx-x", "gy-y", "d_goal", "cx", "cy", "cx-x", "cy-y", "d_cand",
    "n_enemy", "d_min_enemy", "n_vis", "seen",
)  # fmt: skip
N_FEATURES = len(FEATURE_NAMES)
EXPOSURE_FEATURE_NAMES = FEATURE_NAMES + ("path_seen", "stay_seen", "cone_margin", "enemy_facing", "d_cand_goal")
LOOKAHEAD_FEATURE_NAMES = EXPOSURE_FEATURE_NAMES + ("via_seen", "via_time")
FEATURE_SCHEMAS: dict[str, tuple[str, ...]] = {
    "paper": FEATURE_NAMES, "exposure": EXPOSURE_FEATURE_NAMES, "lookahead": LOOKAHEAD_FEATURE_NAMES,
    "detour": LOOKAHEAD_FEATURE_NAMES, "imagined": LOOKAHEAD_FEATURE_NAMES,
}
"""Feature names by schema name; a checkpoint records its schema's name and names."""
FEATURE_TIMES = tuple(0.5 * j for j in range(1, 11))
"""Prediction times (s) of path_seen and stay_seen."""
VIA_TIMES = tuple(0.5 * j for j in range(1, 31))
"""Prediction times (s) of via_seen: the 15 s the rollout oracle looks ahead."""
VIA_SPREAD = (-1.0, 0.0, 1.0)
"""Heading hypotheses of via_seen, in standard deviations of the drift: after 15 s the drift's spread is
about 44 degrees, which one constant-velocity track ignores; these three priced routes better
(docs/method.md)."""
DETOUR_CLEARANCE = 0.5
"""How far (m) the detour schema's routes keep off the obstacles' corners: the agent's radius and 0.2 m."""
ROUTE_SCHEMAS = ("lookahead", "detour", "imagined")
"""The schemas whose via_seen and via_time price a route through the candidate."""
ROUTE_W_TIME = 0.1
"""Route's weight of a route's time to the goal (s) against its predicted seconds seen."""
VIA_SEEN, VIA_TIME = LOOKAHEAD_FEATURE_NAMES.index("via_seen"), LOOKAHEAD_FEATURE_NAMES.index("via_time")


def route_cost(now, w_time: float = ROUTE_W_TIME):
    """via_seen + w_time * via_time of raw route-schema features (..., F), numpy or torch: the rollout
    oracle's cost (SPEC section 8) predicted from what the robot knows."""
    return now[..., VIA_SEEN] + w_time * now[..., VIA_TIME]


@dataclass(frozen=True)
class Imagined:
    """The imagined schema's routes and enemy futures for one decision (actors/imagination.py)."""

    slots: np.ndarray
    """(N,) the candidate slots imagined (the valid ones); the others get via_seen = via_time = 0."""
    points: np.ndarray
    """(N, T, 2) where each slot's route is at `VIA_TIMES`."""
    arrive: np.ndarray
    """(N,) when each route reaches the goal (s)."""
    tracks: np.ndarray
    """(D, T, M, 2) the enemies' positions at `VIA_TIMES` in each of D draws of their dynamics."""
    headings: np.ndarray
    """(D, T, M) their headings there."""


#: cone_margin is clipped to +-this (m): farther from every sector than this is as safe as it gets.
MARGIN_CLIP = 5.0


@functools.lru_cache(maxsize=8)
def feature_hypotheses(spread: tuple[float, ...], turn_std: float, dt: float) -> HeadingHypotheses | None:
    """The heading hypotheses the exposure features predict with at `FEATURE_TIMES`, for enemies turned by
    N(0, turn_std) every dt seconds; None (constant velocity) for an empty `spread`."""
    if not len(spread):
        return None
    steps = np.maximum(1, np.round(np.asarray(FEATURE_TIMES) / dt).astype(int))
    return HeadingHypotheses.after(steps, spread, turn_std, dt)


@functools.lru_cache(maxsize=8)
def via_hypotheses(turn_std: float, dt: float) -> HeadingHypotheses:
    """The heading hypotheses via_seen predicts with at `VIA_TIMES`, for enemies turned by N(0, turn_std)
    every dt seconds."""
    steps = np.maximum(1, np.round(np.asarray(VIA_TIMES) / dt).astype(int))
    return HeadingHypotheses.after(steps, VIA_SPREAD, turn_std, dt)


def feature_names(schema: str) -> tuple[str, ...]:
    """The names of a feature schema, in order."""
    try:
        return FEATURE_SCHEMAS[schema]
    except KeyError:
        raise ValueError(f"unknown feature schema {schema!r}; known: {', '.join(FEATURE_SCHEMAS)}") from None
#: d_min_enemy when there are no enemies: farther than anything in the 20 x 20 m workspace.
NO_ENEMY_DISTANCE = 30.0


def candidate_features(
    agent_pos: np.ndarray,
    agent_vel: np.ndarray,
    goal: np.ndarray,
    cands: Candidates,
    enemies: EnemyState,
    occluders: Obstacles | np.ndarray,
    seen: bool,
    schema: str = "paper",
    enemy_velocity: np.ndarray | None = None,
    v_max: float = 1.0,
    hypotheses: HeadingHypotheses | None = None,
    leg_seconds: float | None = None,
    via: HeadingHypotheses | None = None,
    imagined: Imagined | None = None,
) -> np.ndarray:
    """(C, F) float32 features of `schema` in its order; padded slots are zeros. The exposure schema also
    needs the enemies' velocities and the speed cap, and predicts with `hypotheses` (`feature_hypotheses`;
    None = constant velocity); the lookahead schema also needs the decision period `leg_seconds` and its
    hypotheses `via` (`via_hypotheses`); the imagined schema, instead of those two, its `imagined` routes.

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
    if schema != "paper":
        feature_names(schema)  # an unknown schema is an error, not the paper's
        if enemy_velocity is None:
            raise ValueError(f"the {schema!r} feature schema needs enemy_velocity")
        parts = [f, exposure_features(agent_pos, goal, cands, enemies, enemy_velocity, occluders, v_max, hypotheses)]
        if schema == "imagined":
            if imagined is None:
                raise ValueError("the 'imagined' feature schema needs the imagined routes (actors/imagination.py)")
            parts.append(imagined_features(imagined, C, enemies, occluders))
        elif schema in ("lookahead", "detour"):
            if leg_seconds is None or via is None:
                raise ValueError(f"the {schema!r} feature schema needs leg_seconds and via")
            detour = schema == "detour"
            if detour and not isinstance(occluders, Obstacles):
                raise ValueError("the 'detour' feature schema needs the obstacles as an Obstacles, not their edges")
            parts.append(
                via_features(agent_pos, goal, cands, enemies, enemy_velocity, occluders, v_max, leg_seconds, via, detour)
            )
        f = np.concatenate(parts, axis=1)
    f[~present] = 0.0
    return f.astype(np.float32)


def exposure_features(
    agent_pos: np.ndarray,
    goal: np.ndarray,
    cands: Candidates,
    enemies: EnemyState,
    enemy_velocity: np.ndarray,
    occluders: Obstacles | np.ndarray,
    v_max: float,
    hypotheses: HeadingHypotheses | None = None,
) -> np.ndarray:
    """(C, 5) path_seen, stay_seen, cone_margin, enemy_facing, d_cand_goal (see the module docstring),
    measured at each candidate's approach point."""
    target = cands.approach
    C = len(target)
    out = np.zeros((C, 5))
    out[:, 4] = np.hypot(*(np.asarray(goal) - target).T)
    if enemies.count == 0:
        out[:, 2] = MARGIN_CLIP
        return out
    times = np.asarray(FEATURE_TIMES)
    rel = target - agent_pos
    dist = np.hypot(rel[:, 0], rel[:, 1])
    unit = rel / np.maximum(dist, 1e-9)[:, None]
    travelled = np.minimum(v_max * times[None], dist[:, None])  # (C, T)
    moving = v_max * times[None] < dist[:, None]
    path = agent_pos + travelled[..., None] * unit[:, None]
    stay = np.repeat(target[:, None], len(times), axis=1)
    points = np.concatenate([path, stay])
    if hypotheses is None:
        seen = predicted_seen(points, times, enemies, enemy_velocity, occluders).astype(float)
    else:
        seen = hypotheses.seen_chance(points, enemies, enemy_velocity, occluders)
    on_way = (seen[:C] * moving).sum(axis=1)
    out[:, 0] = np.where(moving.any(axis=1), on_way / np.maximum(moving.sum(axis=1), 1), 0.0)
    out[:, 1] = seen[C:].mean(axis=1)
    # Nearest sector, ignoring occlusion: inside, the way out (radially or across the nearer edge); outside,
    # the lateral distance beyond the aperture or the radial distance beyond the range, whichever is larger.
    d = target[:, None] - enemies.pos[None]  # (C, M, 2)
    r = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)
    cos_h, sin_h, _ = enemies.trig
    along = (d[..., 0] * np.array(cos_h) + d[..., 1] * np.array(sin_h)) / r
    angle = np.arccos(np.clip(along, -1.0, 1.0))
    half = np.asarray(enemies.aperture, dtype=float) / 2
    R = enemies.fov_range
    inside = (r <= R) & (angle <= half)
    margin_in = -np.minimum(R - r, r * np.sin(np.minimum(half - angle, np.pi / 2)))
    margin_out = np.maximum(r * np.sin(np.clip(angle - half, 0.0, np.pi / 2)), r - R)
    margin = np.where(inside, margin_in, margin_out)
    out[:, 2] = np.clip(margin.min(axis=1), -MARGIN_CLIP, MARGIN_CLIP)
    nearest = r.argmin(axis=1)
    out[:, 3] = along[np.arange(C), nearest]
    return out


def via_features(
    agent_pos: np.ndarray,
    goal: np.ndarray,
    cands: Candidates,
    enemies: EnemyState,
    enemy_velocity: np.ndarray,
    occluders: Obstacles | np.ndarray,
    v_max: float,
    leg_seconds: float,
    via: HeadingHypotheses,
    detour: bool = False,
) -> np.ndarray:
    """(C, 2) via_seen and via_time (see the module docstring): the route heads for each candidate's approach
    point for at most `leg_seconds`, then for the goal, straight or (`detour`, `occluders` an `Obstacles`)
    around the obstacles; only the times before it arrives count."""
    times = np.asarray(VIA_TIMES)
    points, arrive = via_routes(agent_pos, goal, cands.approach, v_max, leg_seconds, occluders if detour else None)
    out = np.zeros((len(arrive), 2))
    out[:, 1] = arrive
    if enemies.count:
        seen = via.seen_chance(points, enemies, enemy_velocity, occluders)
        out[:, 0] = (seen * (times[None] <= arrive[:, None])).sum(axis=1) * (times[1] - times[0])
    return out


def imagined_features(imagined: Imagined, count: int, enemies: EnemyState, occluders: Obstacles | np.ndarray) -> np.ndarray:
    """(count, 2) via_seen and via_time of the imagined schema: the seconds each imagined route is seen
    before it arrives (sector or ring, line of sight), averaged over the enemy draws, and its arrival time."""
    out = np.zeros((count, 2))
    slots = imagined.slots
    out[slots, 1] = imagined.arrive
    if enemies.count and len(slots):
        times = np.asarray(VIA_TIMES)
        before = times[None] <= imagined.arrive[:, None]
        seen = [
            (seen_by_tracks(imagined.points, tracks, headings, enemies.aperture, enemies, occluders).any(axis=2) & before).sum(axis=1)
            for tracks, headings in zip(imagined.tracks, imagined.headings, strict=True)
        ]  # fmt: skip
        out[slots, 0] = np.mean(seen, axis=0) * (times[1] - times[0])
    return out


def via_routes(
    agent_pos: np.ndarray,
    goal: np.ndarray,
    approach: np.ndarray,
    v_max: float,
    leg_seconds: float,
    detour: Obstacles | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """((C, T, 2), (C,)): where via_seen's route through each approach point is at `VIA_TIMES`, and when it
    arrives at the goal. It heads for the point at `v_max` for at most `leg_seconds`, then for the goal,
    straight or (`detour`) around those obstacles' corners; it stays at the goal once there."""
    times = np.asarray(VIA_TIMES)
    p = np.asarray(agent_pos, dtype=float)
    g = np.asarray(goal, dtype=float)
    rel = approach - p
    d1 = np.hypot(rel[:, 0], rel[:, 1])
    t1 = np.minimum(leg_seconds, d1 / v_max)
    turn = p + rel * (v_max * t1 / np.maximum(d1, 1e-9))[:, None]  # where the route turns for the goal
    first = p + rel[:, None] * (v_max * np.minimum(times[None], t1[:, None]) / np.maximum(d1, 1e-9)[:, None])[..., None]
    walked = v_max * np.maximum(times[None] - t1[:, None], 0.0)  # (C, T) metres along the second leg
    if detour is not None:
        second, d2 = _along_routes(detour.routes_to(turn, g, DETOUR_CLEARANCE), walked)
    else:
        rest = g - turn
        d2 = np.hypot(rest[:, 0], rest[:, 1])
        second = turn[:, None] + (np.minimum(walked, d2[:, None]) / np.maximum(d2, 1e-9)[:, None])[..., None] * rest[:, None]
    points = np.where((times[None] <= t1[:, None])[..., None], first, second)
    return points, t1 + d2 / v_max


def _along_routes(routes: list[np.ndarray], walked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((C, T, 2), (C,)): the point `walked[c, t]` metres along polyline c (held at its end), and each length."""
    points = np.empty((*walked.shape, 2))
    lengths = np.empty(len(routes))
    for c, route in enumerate(routes):
        at = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route, axis=0).T))])
        lengths[c] = at[-1]
        points[c, :, 0] = np.interp(walked[c], at, route[:, 0])
        points[c, :, 1] = np.interp(walked[c], at, route[:, 1])
    return points, lengths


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
