"""The adder: decisions -> SMDP transitions (SPEC section 3), batched for the wire.

A decision's transition is (h_t, a_t, R_t, gamma^tau, h_{t+1}, terminal, truncated) where h_{t+1} is the
full next candidate tensor with its masks, so the learner recomputes the Double-DQN argmax at every update
(never a stale precomputed next sequence). Initial priorities are computed here from the actor's own copy of
the network (Ape-X), with the same target formula the learner uses.
"""

from __future__ import annotations

import numpy as np

from common.model import DTQN, td_error_for_priorities


class SMDPAdder:
    """Collects decisions and hands out stacked batches of `batch_size` transitions."""

    def __init__(self, batch_size: int):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.batch_size = batch_size
        self._rows: list[dict[str, np.ndarray]] = []

    def add(
        self,
        obs: dict[str, np.ndarray],
        action: int,
        ret: float,
        discount: float,
        next_obs: dict[str, np.ndarray],
        terminal: bool,
        truncated: bool,
    ) -> None:
        self._rows.append(
            {
                "obs": obs["obs"],
                "obs_mask": obs["obs_mask"],
                "pad_mask": obs["pad_mask"],
                "action": np.int64(action),
                "reward": np.float32(ret),
                "discount": np.float32(discount),
                "next_obs": next_obs["obs"],
                "next_obs_mask": next_obs["obs_mask"],
                "next_pad_mask": next_obs["pad_mask"],
                "terminal": np.uint8(terminal),
                "truncated": np.uint8(truncated),
            }
        )

    def ready(self) -> bool:
        return len(self._rows) >= self.batch_size

    def __len__(self) -> int:
        return len(self._rows)

    def pop(self, model: DTQN | None) -> dict[str, np.ndarray]:
        """Stack everything collected so far; priorities from `model` (or 1.0 before any weights)."""
        rows, self._rows = self._rows, []
        batch = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
        if model is None:
            batch["priority"] = np.ones(len(rows), dtype=np.float32)
        else:
            batch["priority"] = np.maximum(td_error_for_priorities(model, batch), 1e-3).astype(np.float32)
        return batch
