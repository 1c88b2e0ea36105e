"""Route: a hand-written selector that reads the lookahead features (common/features.py) and takes the
candidate whose straight route to the goal is cheapest, via_seen + w_time * via_time, the rollout oracle's
cost (SPEC section 8) predicted from what the robot knows instead of simulated. Deployable; it is the
reference for what a learned selector over the same features adds (docs/method.md)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from common.config import EnvConfig
from common.features import ROUTE_SCHEMAS, ROUTE_W_TIME, route_cost


class RoutePolicy:
    def __init__(self, w_time: float = ROUTE_W_TIME, features: str = "lookahead"):
        """
        Args:
            w_time: weight of the route's time to the goal (s) against its predicted seconds seen.
            features: the schema whose routes it prices: 'lookahead' (straight), 'detour' (around the obstacles)
                or 'imagined' (the hiding tracker's own route against draws of the enemy dynamics).
        """
        if not w_time >= 0:
            raise ValueError(f"need w_time >= 0, got {w_time}")
        if features not in ROUTE_SCHEMAS:
            raise ValueError(f"route reads a schema of {ROUTE_SCHEMAS}, got {features!r}")
        self.w_time = w_time
        self.features = features

    def env_config(self, base: EnvConfig) -> EnvConfig:
        """`base`'s pipeline with the route's feature schema."""
        return dataclasses.replace(base, candidates=dataclasses.replace(base.candidates, features=self.features))

    def reset(self) -> None:
        pass

    def select(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        cost = np.where(obs["obs_mask"].astype(bool), route_cost(obs["obs"][:, -1], self.w_time), np.inf)
        return int(np.argmin(cost))
