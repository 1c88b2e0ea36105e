"""The adder: decisions -> SMDP transitions (SPEC section 3), batched for the wire.

A decision's transition is (h_t, a_t, R_t, gamma^tau, h_{t+1}, terminal, truncated) where h_{t+1} is the
full next candidate tensor with its masks, so the learner recomputes the Double-DQN argmax at every update
(never a stale precomputed next sequence). With n-step returns (Ape-X, R2D2) a transition spans the next n
decisions instead: R = R_t + d_t R_{t+1} + ... with d the decisions' gamma^tau, discount the product of
the n d's and h_{t+n} the observation to bootstrap from; an episode's last decisions get shorter spans.
The learner's target formula is unchanged, as it reads the discount from the transition. Initial priorities are computed here from the actor's own copy of
the network (Ape-X), with the same target formula the learner uses.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from common.model import DTQN, td_error_for_priorities


class SMDPAdder:
    """Collects decisions and hands out stacked batches of `batch_size` transitions."""

    def __init__(self, batch_size: int, n_step: int = 1):
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        self.batch_size = batch_size
        self.n_step = n_step
        self._rows: list[dict[str, np.ndarray]] = []
        self._open: deque[dict[str, np.ndarray]] = deque()  # decisions whose n-step span is not complete yet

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
        self._open.append(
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
        if terminal or truncated:
            while self._open:
                self._rows.append(self._span())
                self._open.popleft()
        elif len(self._open) == self.n_step:
            self._rows.append(self._span())
            self._open.popleft()

    def _span(self) -> dict[str, np.ndarray]:
        """The transition from the oldest open decision to the newest one."""
        first, last = self._open[0], self._open[-1]
        ret, discount = 0.0, 1.0
        for row in self._open:
            ret += discount * float(row["reward"])
            discount *= float(row["discount"])
        nxt = {key: last[key] for key in ("next_obs", "next_obs_mask", "next_pad_mask", "terminal", "truncated")}
        return {**first, **nxt, "reward": np.float32(ret), "discount": np.float32(discount)}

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
