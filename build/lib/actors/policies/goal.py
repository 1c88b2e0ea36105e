"""Always the goal: the trivial selector, so a pipeline's tracker is measured alone (the lower reference of
every ablation row; the bridge's 'goal' selector is the same rule)."""

from __future__ import annotations

from typing import Any

import numpy as np


class GoalPolicy:
    def reset(self) -> None:
        pass

    def select(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        return 0
