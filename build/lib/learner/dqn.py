"""Double-DQN update of the DTQN (SPEC section 3).

Target y = R + gamma^tau (1 - terminal) Q_target(h', argmax_{valid i} Q_online(h', i)), recomputed at every
update from the stored next-state candidates (``common.model.double_dqn_target``, the same function actors
use for initial priorities). The loss is importance-weighted: mean_b w_b l(y_b - Q_b), with
l(d) = d^2 / 2 (the paper's MSE) or the Huber loss (equal to d^2 / 2 for |d| <= delta). The weights come
from the replay already normalized (by their maximum, as in PER); they are used as given.

Rows flagged as demonstrations add DQfD's large-margin loss (Hester et al., 2018), averaged over those rows:
max_{valid a} [Q(h, a) + margin [a != a_E]] - Q(h, a_E). It is zero once the demonstrated candidate's value
leads every other valid one by the margin, so it shapes the ranking without fixing the values' scale.

Threading is the learner's business: nothing here calls ``torch.set_num_threads``.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from common.config import DemoConfig, DQNConfig
from common.model import DTQN, batch_to_tensors, double_dqn_target, model_from_dict, model_to_dict


@dataclasses.dataclass(frozen=True)
class UpdateResult:
    """What one update reports back to the learner loop and the replay."""

    td_errors: np.ndarray
    """|y - Q(h, a)| per sampled transition (B,) float32, before the step: the new priorities."""
    loss: float
    """The importance-weighted loss that was minimized."""
    mean_q: float
    """Mean Q(h, a) over the batch, before the step."""
    grad_norm: float
    """Global gradient norm before clipping (NaN or inf: the step was skipped)."""
    margin_loss: float = math.nan
    """The large-margin loss over the batch's demonstrations (NaN: none in the batch)."""


class DoubleDQN:
    """Online DTQN, its target copy, Adam, and the update counter that schedules target refreshes.

    ``cfg.grad_clip`` <= 0 disables clipping (the norm is still reported). A step whose gradient is not
    finite is skipped (counted in ``skipped_steps``) so one bad batch cannot turn every weight into NaN.
    """

    def __init__(self, online: DTQN, cfg: DQNConfig | None = None, demos: DemoConfig | None = None) -> None:
        self.cfg = cfg = cfg if cfg is not None else DQNConfig()
        self.demos = demos if demos is not None else DemoConfig()
        if cfg.loss not in ("mse", "huber"):
            raise ValueError(f"DQNConfig.loss must be 'mse' or 'huber', got {cfg.loss!r}")
        if cfg.target_update not in ("hard", "polyak"):
            raise ValueError(f"DQNConfig.target_update must be 'hard' or 'polyak', got {cfg.target_update!r}")
        if cfg.target_update == "hard" and cfg.target_period < 1:
            raise ValueError(f"DQNConfig.target_period must be >= 1, got {cfg.target_period}")
        if cfg.target_update == "polyak" and not 0.0 < cfg.polyak_tau <= 1.0:
            raise ValueError(f"DQNConfig.polyak_tau must be in (0, 1], got {cfg.polyak_tau}")
        if cfg.lr <= 0 or cfg.huber_delta <= 0:
            raise ValueError(f"DQNConfig.lr and huber_delta must be positive, got {cfg.lr}, {cfg.huber_delta}")
        self.online = online.train()
        self.target = copy.deepcopy(online).eval().requires_grad_(False)
        # fused: one kernel for all parameters; on one core it is ~5x faster than the foreach step here.
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=cfg.lr, fused=True)
        self.updates = 0
        """Optimizer steps taken so far (restored by ``load_state_dict``)."""
        self.skipped_steps = 0
        """Updates whose gradient was NaN or inf and that were therefore not applied."""

    def update(
        self,
        batch: Mapping[str, np.ndarray | torch.Tensor],
        weights: np.ndarray | torch.Tensor,
        demo: np.ndarray | None = None,
    ) -> UpdateResult:
        """One gradient step on a sampled batch (wire layout, SPEC section 4) with IS weights (B,); ``demo``
        (B,) bool flags the rows that are demonstrations (their action is the expert's).

        Raises ValueError on a malformed batch, weights or flags (nothing is changed then).
        """
        t = batch_to_tensors(batch, self.online.cfg)
        b = t["action"].shape[0]
        w = torch.as_tensor(weights, dtype=torch.float32)
        if tuple(w.shape) != (b,) or not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
            raise ValueError(f"weights must be (B,) = ({b},), finite and non-negative; got shape {tuple(w.shape)}")
        is_demo = torch.as_tensor(np.zeros(b, bool) if demo is None else np.asarray(demo, bool))
        if tuple(is_demo.shape) != (b,):
            raise ValueError(f"demo flags must be (B,) = ({b},), got shape {tuple(is_demo.shape)}")

        # The online net's next-state pass runs without a graph: folding it into the current pass (one 2B
        # forward) makes backward pay for B rows whose gradient is zero (bench/learner_throughput.py "dtqn-2B": slower).
        q_all = self.online(t["obs"], t["pad_mask"])
        q = q_all.gather(1, t["action"][:, None]).squeeze(1)
        with torch.no_grad():
            next_q_online = self.online(t["next_obs"], t["next_pad_mask"])
            next_q_target = self.target(t["next_obs"], t["next_pad_mask"])
            y = double_dqn_target(
                next_q_online, next_q_target, t["next_obs_mask"], t["reward"], t["discount"], t["terminal"]
            )
        td = y - q
        if self.cfg.loss == "mse":
            per_sample = 0.5 * td.square()
        else:
            per_sample = F.huber_loss(q, y, reduction="none", delta=self.cfg.huber_delta)
        loss = (w * per_sample).mean()
        margin_loss = math.nan
        if bool(is_demo.any()):
            expert = F.one_hot(t["action"][is_demo], q_all.shape[1]).bool()
            rival = (q_all[is_demo] + self.demos.margin * ~expert).masked_fill(~t["obs_mask"][is_demo], -math.inf)
            margin = (rival.max(1).values - q[is_demo]).mean()
            loss = loss + self.demos.weight * margin
            margin_loss = float(margin.detach())

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        max_norm = self.cfg.grad_clip if self.cfg.grad_clip > 0 else float("inf")
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.online.parameters(), max_norm, foreach=True))
        if not math.isfinite(grad_norm):
            self.skipped_steps += 1
            self.optimizer.zero_grad(set_to_none=True)
        else:
            self.optimizer.step()
            self.updates += 1
            self._refresh_target()
        return UpdateResult(
            td_errors=td.detach().abs().numpy().astype(np.float32, copy=False),
            loss=float(loss.detach()),
            mean_q=float(q.detach().mean()),
            grad_norm=grad_norm,
            margin_loss=margin_loss,
        )

    @torch.no_grad()
    def sync_target(self) -> None:
        """Copy the online weights into the target network (a hard update)."""
        self.target.load_state_dict(self.online.state_dict())

    @torch.no_grad()
    def _refresh_target(self) -> None:
        if self.cfg.target_update == "hard":
            if self.updates % self.cfg.target_period == 0:
                self.sync_target()
            return
        for target, online in zip(self.target.parameters(), self.online.parameters(), strict=True):
            target.lerp_(online, self.cfg.polyak_tau)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: online and target weights, Adam state, update counter, model config."""
        return {
            "model": model_to_dict(self.online.cfg),
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore from ``state_dict()``; raises ValueError if it was made for a differently shaped model."""
        model_from_dict(state["model"], expect=self.online.cfg)
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
