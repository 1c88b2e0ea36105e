"""Q-networks of the learned baselines (paper section V-C), shared by the actors and the learners.

- ``LSTMQNetwork``: the LSTM Q-network of the "LSTM (end-to-end)" and "LSTM HL + MPC" baselines. It has the
  DTQN's interface (``forward(obs (B, C, k, F), pad_mask (B, k)) -> q (B, C)``, a ``.cfg`` ModelConfig) and
  its fixed feature normalization (the same offset and scale buffers, travelling in every state dict), so
  the actors, the wire, the replay and ``learner.dqn.DoubleDQN`` take it unchanged. ``common.networks``
  builds either network from ``ModelConfig.arch`` and loads it from a learner checkpoint.
- ``EnCoMPQNetwork``: the offline CQL network of the EnCoMP baseline (``learner/cql.py``), which maps the
  current candidates' features (C, F) to Q values over 8 heading bins.
- The 8 heading directions (bin b points at b * 45 deg, counter-clockwise from +x) that the heading env,
  the EnCoMP policy and the CQL learner share.

LSTM design choices (the paper does not describe its LSTM):

- Per candidate: normalized features -> Linear(F, d_model) + ReLU -> ``n_layers`` stacked LSTM layers of
  width d_model -> the top layer's hidden state at the last real position -> MLP head
  (d_model -> dim_feedforward -> 1). With the defaults that is ~75k parameters, the DTQN has ~67k.
- Padding sits at the front (SPEC section 2); the net moves each sequence's real steps to the start (a
  gather) and reads the output at its last real step. An LSTM is causal, so nothing after that step (the
  padding, now at the back) can reach it: Q is exactly independent of padded values, and the first step's
  state starts from zeros as it does for a sequence without padding. No packing (pack_padded_sequence
  sorts and splits the batch on every call; at k <= 3 the wasted steps cost less).
- Shared prefix (like the DTQN's packing): with history_mode "chosen" the k-1 history steps are the same
  for every candidate, so for batches of at least 32 sequences where that holds exactly the LSTM runs them
  once per observation and then one step per candidate: the same function (up to float rounding) with
  ~2.5x fewer LSTM steps at k = 3, C = 9, which is what the learner's updates see.
- The weights do not depend on k, so a k = 3 net reads a 1-step sequence exactly as a k = 1 net with the
  same weights would (tests/test_learned_baselines.py checks this).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn

from common.config import ModelConfig
from common.model import (
    DEFAULT_FEATURE_OFFSETS, DEFAULT_FEATURE_SCALES, check_obs_shapes, feature_normalization,
    register_feature_normalization,
)

_SHARED_MIN_SEQUENCES = 32
"""Below this many candidate sequences (one observation at act time) the shared-prefix path's extra small LSTM
calls cost more than the steps they save, so the sequences run as they are."""

N_HEADING_BINS = 8
HEADING_ANGLES = np.arange(N_HEADING_BINS) * (2 * np.pi / N_HEADING_BINS)
"""(8,) the bins' headings in rad, counter-clockwise from +x."""
HEADING_ANGLES.flags.writeable = False
HEADING_DIRECTIONS = np.stack([np.cos(HEADING_ANGLES), np.sin(HEADING_ANGLES)], axis=1)
"""(8, 2) unit vectors; bin b points at b * 45 deg, counter-clockwise from +x (0 = east, 2 = north)."""
HEADING_DIRECTIONS.flags.writeable = False


def heading_bin(displacement: np.ndarray) -> np.ndarray:
    """The heading bin (int64, leading shape of ``displacement`` (..., 2)) nearest each direction."""
    d = np.asarray(displacement, dtype=np.float64)
    angle = np.arctan2(d[..., 1], d[..., 0])
    return np.rint(angle / (2 * np.pi / N_HEADING_BINS)).astype(np.int64) % N_HEADING_BINS


class LSTMQNetwork(nn.Module):
    """LSTM over each candidate's k-step history -> one Q value per candidate; see the module docstring.

    Uses ModelConfig's n_features, history (k), d_model (LSTM width), n_layers (stacked LSTM layers),
    dim_feedforward (head width) and dropout (between LSTM layers); n_heads is unused.
    """

    def __init__(
        self,
        cfg: ModelConfig | None = None,
        feature_offsets: tuple[float, ...] | None = None,
        feature_scales: tuple[float, ...] | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else ModelConfig(arch="lstm")
        if cfg.arch != "lstm":
            raise ValueError(
                f"LSTMQNetwork needs ModelConfig.arch 'lstm', got {cfg.arch!r} (common.networks.build_model builds any arch)"
            )
        if min(cfg.n_features, cfg.history, cfg.d_model, cfg.n_layers, cfg.dim_feedforward) < 1:
            raise ValueError(f"model sizes must be positive: {cfg}")
        if not 0.0 <= cfg.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {cfg.dropout}")
        offsets, scales = feature_normalization(cfg.features)
        register_feature_normalization(self, cfg.n_features, feature_offsets or offsets, feature_scales or scales)
        self.register_buffer("steps", torch.arange(cfg.history), persistent=False)
        self.embed = nn.Linear(cfg.n_features, cfg.d_model)
        self.lstm = nn.LSTM(
            cfg.d_model, cfg.d_model, num_layers=cfg.n_layers, batch_first=True,
            dropout=cfg.dropout if cfg.n_layers > 1 else 0.0,
        )  # fmt: skip
        self.head = nn.Sequential(
            nn.Linear(cfg.d_model, cfg.dim_feedforward), nn.ReLU(), nn.Linear(cfg.dim_feedforward, 1)
        )

    def forward(self, obs: torch.Tensor, pad_mask: torch.Tensor) -> torch.Tensor:
        """Q values (B, C) of every candidate; obs (B, C, k, F) raw features, pad_mask (B, k) front padding.

        Raises ValueError on wrong shapes or a pad mask that is not front padding ending in a real step.
        """
        b, c, k, f = check_obs_shapes(self.cfg, obs, pad_mask)
        real = pad_mask.to(torch.bool)
        length = real.sum(-1)  # (B,)
        first_real = (k - length)[:, None]
        if not bool((real == (self.steps[None] >= first_real)).all()) or not bool(real[:, -1].all()):
            raise ValueError("pad_mask must be front padding with a real last position (SPEC section 2)")
        obs = obs.to(torch.float32)
        if b * c >= _SHARED_MIN_SEQUENCES and k > 1 and bool((obs[:, 1:, :-1] == obs[:, :1, :-1]).all()):
            return self._shared_prefix(obs, real)
        x = (obs - self.feature_offset) / self.feature_scale
        full = bool((length == k).all())
        if not full:
            # Real steps to the front; the positions after them repeat the last step and are never read.
            index = (self.steps[None] + first_real).clamp_(max=k - 1)  # (B, k)
            x = x.gather(2, index[:, None, :, None].expand(b, c, k, f))
        out, _ = self.lstm(torch.relu(self.embed(x.reshape(b * c, k, f))))  # (B*C, k, d)
        if full:
            last = out[:, -1]
        else:
            pick = (length - 1).repeat_interleave(c)
            last = out[torch.arange(b * c, device=out.device), pick]
        return self.head(last).view(b, c)

    def _shared_prefix(self, obs: torch.Tensor, real: torch.Tensor) -> torch.Tensor:
        """``forward`` when the k-1 history steps are the same for every candidate of an observation: the
        LSTM runs them once per observation (a padded step leaves the zero state untouched, so the first
        real step starts from zeros as in the general path), then one step per candidate from that state."""
        b, c, k, _ = obs.shape
        prefix = torch.relu(self.embed((obs[:, 0, :-1] - self.feature_offset) / self.feature_scale))  # (B, k-1, d)
        shape = (self.cfg.n_layers, b, self.cfg.d_model)
        h, cell = prefix.new_zeros(shape), prefix.new_zeros(shape)
        for j in range(k - 1):
            _, (h_new, c_new) = self.lstm(prefix[:, j : j + 1], (h, cell))
            keep = real[None, :, j, None]
            h, cell = torch.where(keep, h_new, h), torch.where(keep, c_new, cell)
        last = torch.relu(self.embed((obs[:, :, -1] - self.feature_offset) / self.feature_scale))  # (B, C, d)
        state = (h.repeat_interleave(c, dim=1), cell.repeat_interleave(c, dim=1))
        out, _ = self.lstm(last.reshape(b * c, 1, -1), state)
        return self.head(out[:, 0]).view(b, c)


# -- EnCoMP (offline CQL) ---------------------------------------------------------------------------------

ENCOMP_ARCH = "encomp-cql-v1"
"""Architecture tag of an EnCoMP network description; bumped whenever its parameter layout changes."""


@dataclasses.dataclass(frozen=True)
class EnCoMPNetConfig:
    """The EnCoMP Q-network's sizes (stored in its checkpoint)."""

    n_candidates: int = 9
    """C: candidate slots of the state (the goal first, then obstacles nearest first, padded)."""
    n_features: int = 16
    """Per-candidate features (the SPEC's 16-D schema)."""
    n_actions: int = N_HEADING_BINS
    """Heading bins."""
    hidden: int = 256
    """Width of each hidden layer."""
    n_layers: int = 2
    """Hidden layers of the MLP."""

    def __post_init__(self) -> None:
        if min(self.n_candidates, self.n_features, self.n_actions, self.hidden, self.n_layers) < 1:
            raise ValueError(f"EnCoMP network sizes must be positive: {self}")


class EnCoMPQNetwork(nn.Module):
    """State (B, C, F) raw candidate features + validity mask (B, C) -> Q (B, n_actions) over heading bins.

    EnCoMP's state is a cover map and a threat map; here it is their counterpart in HAVEN's schema, the
    current candidates' features: cover = the obstacle candidates' positions relative to the agent and
    their n_vis, threat = d_min_enemy, n_enemy, seen. The slots are ordered (goal, then nearest obstacles),
    so an MLP over the flattened, normalized block (padded slots zeroed) plus the mask reads them by slot.
    """

    def __init__(
        self,
        cfg: EnCoMPNetConfig | None = None,
        feature_offsets: tuple[float, ...] = DEFAULT_FEATURE_OFFSETS,
        feature_scales: tuple[float, ...] = DEFAULT_FEATURE_SCALES,
    ) -> None:
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else EnCoMPNetConfig()
        register_feature_normalization(self, cfg.n_features, feature_offsets, feature_scales)
        width = cfg.n_candidates * (cfg.n_features + 1)
        layers: list[nn.Module] = []
        for _ in range(cfg.n_layers):
            layers += [nn.Linear(width, cfg.hidden), nn.ReLU()]
            width = cfg.hidden
        layers.append(nn.Linear(width, cfg.n_actions))
        self.mlp = nn.Sequential(*layers)

    def forward(self, state: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        c, f = self.cfg.n_candidates, self.cfg.n_features
        if state.dim() != 3 or tuple(state.shape[1:]) != (c, f):
            raise ValueError(f"state must be (B, {c}, {f}), got {tuple(state.shape)}")
        if tuple(mask.shape) != tuple(state.shape[:2]):
            raise ValueError(f"mask must be (B, {c}), got {tuple(mask.shape)}")
        valid = mask.to(torch.float32)
        x = (state.to(torch.float32) - self.feature_offset) / self.feature_scale * valid[..., None]
        return self.mlp(torch.cat([x.flatten(1), valid], dim=1))


def encomp_to_dict(cfg: EnCoMPNetConfig) -> dict[str, Any]:
    """The hyperparameters an EnCoMP checkpoint carries, tagged with its architecture."""
    return {"arch": ENCOMP_ARCH, **dataclasses.asdict(cfg)}


def encomp_from_dict(d: Mapping[str, Any]) -> EnCoMPNetConfig:
    """Inverse of ``encomp_to_dict``; ValueError on another tag, missing or unknown fields, or bad sizes."""
    if not isinstance(d, Mapping) or d.get("arch") != ENCOMP_ARCH:
        raise ValueError(f"not an {ENCOMP_ARCH} network description: {d!r}")
    given = {key: value for key, value in d.items() if key != "arch"}
    names = {field.name for field in dataclasses.fields(EnCoMPNetConfig)}
    if set(given) != names or not all(isinstance(v, int) and not isinstance(v, bool) for v in given.values()):
        raise ValueError(f"EnCoMP network description needs integer fields {sorted(names)}, got {given}")
    return EnCoMPNetConfig(**given)
