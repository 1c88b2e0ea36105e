"""Named world tiers: presets of SPEC section 1's parameters, so methods can be compared on levels.

Under the default world every method reaches the goal in >= 98.7 % of episodes and only exposure separates
them; a tier stresses one thing HAVEN claims to handle. A tier sets only WorldConfig fields that SPEC
section 1 already names (counts, sizes, enemy speed and cone); the world's rules, the step, the metrics
and the evaluation protocol stay the same. Why each number: docs/tiers.md.

Training widens every tier's counts as it widens the default's (SPEC: obstacles 4..10 around the 6 of
evaluation, enemies 3..7 around 5): the same offsets around the tier's own evaluation count. ``mixed``
draws each map's tier from its seed (map_seed mod 4, so any run of 4 consecutive map seeds holds one map of
each tier), for training one policy on all of them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

# This module knows the tiers, not the config classes (common.config applies them to whole configs): it
# works on any world config of common.config.WorldConfig's shape, whose defaults are the default tier.
W = TypeVar("W")

TIERS: dict[str, dict[str, Any]] = {
    "default": {},
    # 18 obstacles at the default sizes fill 3x the area of 6; the generator keeps one agent width
    # plus 0.2 m between circumcircles, so passages are as narrow as SPEC allows and many of them.
    "dense": {"n_obstacles": (18, 18)},
    # 11 enemies: more than twice the default's cones over the same free space, so cover is scarce.
    "swarm": {"n_enemies": (11, 11)},
    # Enemies at 0.6 m/s (0.6x the agent's top speed) with 90 deg cones: the cones sweep a hiding place
    # in a few seconds, so a selector must anticipate where they will be, not see where they are.
    "fast": {"enemy_speed": 0.6, "fov_aperture_deg": 90.0},
}
"""Per tier, the WorldConfig fields it sets (evaluation counts; training widens them, see above)."""

MIXED = "mixed"
MIXED_TIERS = ("default", "dense", "swarm", "fast")
"""The tiers ``mixed`` draws from, map_seed mod 4 picking one."""

PRESETS = (*TIERS, MIXED)
"""Every name --world accepts."""


def _shifted(counts: tuple[int, int], default: tuple[int, int], tier: tuple[int, int]) -> tuple[int, int]:
    """``counts`` moved from the default's evaluation count to the tier's (a range keeps its spread)."""
    lo = max(0, counts[0] + tier[0] - default[0])
    return lo, max(lo, counts[1] + tier[1] - default[1])


def preset_world(world: W, name: str) -> W:
    """``world`` with tier ``name``'s fields (the other fields kept); ``mixed`` keeps the default's."""
    if name not in PRESETS:
        raise ValueError(f"unknown world preset {name!r}; known: {', '.join(PRESETS)}")
    default = type(world)()
    fields = {**{k: getattr(default, k) for t in TIERS.values() for k in t}, **TIERS.get(name, {})}
    return dataclasses.replace(world, preset=name, **fields)  # type: ignore[type-var]


def train_counts(world: Any, name: str, obstacles: tuple[int, int], enemies: tuple[int, int]) -> tuple[tuple[int, int], tuple[int, int]]:
    """Tier ``name``'s training (obstacle, enemy) count ranges: the default world's training ranges
    ``obstacles`` and ``enemies`` moved to the tier's counts (``world``: any world config, for its type)."""
    default = type(world)()
    tier = preset_world(default, name)
    return _shifted(obstacles, default.n_obstacles, tier.n_obstacles), _shifted(enemies, default.n_enemies, tier.n_enemies)


def world_for_map(world: W, map_seed: int) -> W:
    """The world one map is built in: ``world`` itself, or under ``mixed`` the map's tier (its fields set,
    ``world``'s counts moved to the tier's as training's are)."""
    if world.preset != MIXED:  # type: ignore[attr-defined]
        return world
    default = type(world)()
    tier = preset_world(world, MIXED_TIERS[map_seed % len(MIXED_TIERS)])
    return dataclasses.replace(  # type: ignore[type-var]
        tier,
        n_obstacles=_shifted(world.n_obstacles, default.n_obstacles, tier.n_obstacles),  # type: ignore[attr-defined]
        n_enemies=_shifted(world.n_enemies, default.n_enemies, tier.n_enemies),  # type: ignore[attr-defined]
    )
