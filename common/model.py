"""The DTQN subgoal scorer (SPEC section 3), shared by the actors and the learner.

One candidate's input is its history X = [f_{t-k+1}^chosen, ..., f_{t-1}^chosen, f_t^i] of raw 16-D features
(SPEC section 2); Q(h_t, g_t^i) is the network's output at the last position. Layout of a batch:

- ``obs`` (B, C, k, F) float32 raw features,
- ``obs_mask`` (B, C) bool/uint8, 1 = valid candidate,
- ``pad_mask`` (B, k) bool/uint8, 1 = real position, 0 = zero padding at episode start. Padding sits at the
  *front*: the last position is the candidate itself and is never padding.

Design choices (the SPEC leaves them open):

- Fixed feature normalization ``(f - offset) / scale`` whose constants are registered buffers, so they travel
  in every state dict and actors and learner can never normalize differently (no running statistics).
- Pre-norm transformer blocks (LayerNorm before attention and before the feed-forward block, a final
  LayerNorm before the head): the residual stream stays an identity path, which trains stably with the
  large, drifting regression targets of Q-learning and needs no learning-rate warm-up.
- Attention mask = causal AND (key is real OR key is the query itself). Real positions never attend to
  padding, so padded features cannot change Q; a padded position attends only to itself, so no softmax row
  is ever empty (no NaN).
- The last block computes its queries only at the readout positions (the only output Q needs): keys and
  values still cover every position, so the result equals the full computation at a fraction of the cost.
- Shared-prefix packing (see ``DTQN``): with history_mode "chosen" the first k-1 positions are the same for
  every candidate, so they are computed once per observation instead of once per candidate.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from common.config import ModelConfig
from common.features import FEATURE_NAMES, ROUTE_SCHEMAS, feature_names, route_cost


# Workspace [-5, 15]^2 (centre 5, half-width 10), speeds <= 1 m/s, displacements within +-20 m, distances
# <= ~28 m, enemy counts <= ~10: each normalized feature then lies roughly in [-2, 3].
_NORMALIZATION: dict[str, tuple[float, float]] = {
    "x": (5.0, 10.0), "y": (5.0, 10.0), "vx": (0.0, 1.0), "vy": (0.0, 1.0),
    "gx-x": (0.0, 10.0), "gy-y": (0.0, 10.0), "d_goal": (0.0, 10.0),
    "cx": (5.0, 10.0), "cy": (5.0, 10.0), "cx-x": (0.0, 10.0), "cy-y": (0.0, 10.0), "d_cand": (0.0, 10.0),
    "n_enemy": (0.0, 5.0), "d_min_enemy": (0.0, 10.0), "n_vis": (0.0, 5.0), "seen": (0.0, 1.0),
    "path_seen": (0.0, 1.0), "stay_seen": (0.0, 1.0), "cone_margin": (0.0, 2.5), "enemy_facing": (0.0, 1.0),
    "d_cand_goal": (0.0, 10.0), "via_seen": (0.0, 2.0), "via_time": (0.0, 20.0),
}  # fmt: skip
DEFAULT_FEATURE_OFFSETS: tuple[float, ...] = tuple(_NORMALIZATION[n][0] for n in FEATURE_NAMES)
"""Subtracted from each raw feature before scaling (the workspace centre for absolute positions)."""
DEFAULT_FEATURE_SCALES: tuple[float, ...] = tuple(_NORMALIZATION[n][1] for n in FEATURE_NAMES)
"""Fixed per-feature divisors applied after the offset."""


def feature_normalization(schema: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(offsets, scales) of a feature schema (common.features.FEATURE_SCHEMAS), in its order."""
    names = feature_names(schema)
    return tuple(_NORMALIZATION[n][0] for n in names), tuple(_NORMALIZATION[n][1] for n in names)

_PACK_MIN_SEQUENCES = 32
"""Below this many candidate sequences (e.g. one observation at act time) the dozen extra small ops of the
shared-prefix packing cost more than the tokens they save, so the sequences run as they are."""

MODEL_ARCH = "dtqn-prenorm-v1"
"""Architecture tag carried by ``model_to_dict``; bumped whenever the parameter layout changes."""
ARCH_TAGS: dict[str, str] = {"dtqn": MODEL_ARCH, "lstm": "lstm-v1"}
"""``ModelConfig.arch`` -> the versioned tag a model description carries (the LSTM: common/lstm_model.py)."""


class _Block(nn.Module):
    """Pre-norm block: x + Attn(LN(x)), then x + FFN(LN(x)); fused QKV projection, torch's SDPA kernel."""

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.dropout = dropout
        self.norm_attn = nn.LayerNorm(d_model)
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)
        self.norm_ff = nn.LayerNorm(d_model)
        self.ff_in = nn.Linear(d_model, dim_feedforward)
        self.ff_out = nn.Linear(dim_feedforward, d_model)

    def forward(self, x: torch.Tensor, attn_bias: torch.Tensor, n_queries: int) -> torch.Tensor:
        """x (N, L, d) tokens, attn_bias (N, 1, L, L) additive (0 = may attend, -inf = may not).

        Returns the last n_queries tokens: keys and values still come from all L.
        """
        n, length, d = x.shape
        qkv = self.qkv(self.norm_attn(x)).view(n, length, 3, self.n_heads, d // self.n_heads)
        q, key, value = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each (N, H, L, d_head)
        if n_queries < length:
            q, attn_bias, x = q[:, :, -n_queries:], attn_bias[:, :, -n_queries:], x[:, -n_queries:]
        p = self.dropout if self.training else 0.0
        a = F.scaled_dot_product_attention(q, key, value, attn_mask=attn_bias, dropout_p=p)
        x = x + self._drop(self.out(a.transpose(1, 2).reshape(n, n_queries, d)))
        h = self._drop(F.relu(self.ff_in(self.norm_ff(x))))
        return x + self._drop(self.ff_out(h))

    def _drop(self, x: torch.Tensor) -> torch.Tensor:
        # Skipped outright when inactive: at act time (batch 1) every dispatched op is overhead.
        return F.dropout(x, self.dropout, True) if self.training and self.dropout > 0 else x


def register_feature_normalization(
    module: nn.Module, n_features: int, offsets: tuple[float, ...], scales: tuple[float, ...]
) -> None:
    """The fixed feature normalization ``(f - offset) / scale`` as buffers, so it travels in the state dict."""
    if len(offsets) != n_features or len(scales) != n_features:
        raise ValueError(f"feature offsets and scales need {n_features} entries each")
    if not all(math.isfinite(s) and s > 0 for s in scales):
        raise ValueError(f"feature scales must be finite and positive, got {scales}")
    module.register_buffer("feature_offset", torch.tensor(offsets, dtype=torch.float32))
    module.register_buffer("feature_scale", torch.tensor(scales, dtype=torch.float32))


class DTQN(nn.Module):
    """Deep Transformer Q-Network: per-candidate history (k, F) -> one Q value, read at the last position.

    With history_mode "chosen" the first k-1 positions (the chosen subgoals) are the same for every candidate
    of an observation, and under causal attention so are their hidden states. When that holds for the whole
    batch (checked exactly, per call, for batches of at least ``_PACK_MIN_SEQUENCES`` candidate sequences)
    the net packs each observation as one sequence of k-1 + C tokens (the shared prefix, then the C
    candidates, each attending to the real prefix and to itself) instead of C sequences of k tokens: the
    same function with 2.5x fewer tokens at k = 3, C = 9. Otherwise (e.g. history_mode "tile") it runs the
    C sequences as they are. With dropout > 0 the packed prefix shares one dropout draw across candidates.
    """

    def __init__(
        self,
        cfg: ModelConfig | None = None,
        feature_offsets: tuple[float, ...] | None = None,
        feature_scales: tuple[float, ...] | None = None,
    ) -> None:
        """Feature offsets and scales default to those of cfg.features' schema."""
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else ModelConfig()
        _validate_config(cfg)
        if cfg.arch != "dtqn":
            raise ValueError(f"DTQN needs ModelConfig.arch 'dtqn', got {cfg.arch!r} (common.networks.build_model builds any arch)")
        offsets, scales = feature_normalization(cfg.features)
        register_feature_normalization(self, cfg.n_features, feature_offsets or offsets, feature_scales or scales)
        k = cfg.history
        self.register_buffer("causal", torch.ones(k, k, dtype=torch.bool).tril(), persistent=False)
        self.register_buffer("diagonal", torch.eye(k, dtype=torch.bool), persistent=False)
        self.embed = nn.Linear(cfg.n_features, cfg.d_model)
        self.position = nn.Parameter(torch.empty(k, cfg.d_model).normal_(std=0.02))
        self.blocks = nn.ModuleList(
            _Block(cfg.d_model, cfg.n_heads, cfg.dim_feedforward, cfg.dropout) for _ in range(cfg.n_layers)
        )
        self.norm = nn.LayerNorm(cfg.d_model)
        self.head = nn.Linear(cfg.d_model, 1)
        if cfg.route_advice:
            # The untrained network then chooses exactly as the advice (the route rule) does.
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    def forward(self, obs: torch.Tensor, pad_mask: torch.Tensor) -> torch.Tensor:
        """Q values (B, C) of every candidate; obs (B, C, k, F) raw features, pad_mask (B, k)."""
        return self._run(obs, pad_mask, all_positions=False)

    def q_per_position(self, obs: torch.Tensor, pad_mask: torch.Tensor) -> torch.Tensor:
        """The head's output at every position (B, C, k); ``forward`` is its last column.

        Position j depends only on positions <= j (causal), which is what tests and diagnostics inspect.
        """
        return self._run(obs, pad_mask, all_positions=True)

    def _run(self, obs: torch.Tensor, pad_mask: torch.Tensor, all_positions: bool) -> torch.Tensor:
        b, c, k, f = check_obs_shapes(self.cfg, obs, pad_mask)
        obs = obs.to(torch.float32)
        real = pad_mask.to(torch.bool)
        # allowed[b, j, i]: position j may attend to position i (causal, real keys, and always itself).
        allowed = self.causal & (real[:, None, :] | self.diagonal)
        shared = b * c >= _PACK_MIN_SEQUENCES and k > 1 and bool((obs[:, 1:, :-1] == obs[:, :1, :-1]).all())
        if shared:
            tokens = torch.cat([obs[:, 0, :-1], obs[:, :, -1]], dim=1)  # (B, k-1+C, F)
            position = torch.cat([self.position[:-1], self.position[-1:].expand(c, -1)])
            mask = torch.zeros(b, k - 1 + c, k - 1 + c, dtype=torch.bool, device=obs.device)
            mask[:, : k - 1, : k - 1] = allowed[:, :-1, :-1]
            mask[:, k - 1 :, : k - 1] = allowed[:, -1:, :-1]
            mask[:, k - 1 :, k - 1 :] = torch.eye(c, dtype=torch.bool, device=obs.device)
            n_out = c
        else:
            tokens, position, n_out = obs.reshape(b * c, k, f), self.position, 1
            mask = allowed[:, None].expand(b, c, k, k).reshape(b * c, k, k)
        x = self.embed((tokens - self.feature_offset) / self.feature_scale) + position
        length = x.shape[1]
        # Additive form, built once per call and shared by every block and head (a bool mask would be
        # converted inside every attention call).
        bias = torch.zeros(mask.shape, device=obs.device).masked_fill_(~mask, float("-inf"))[:, None]
        for i, block in enumerate(self.blocks):
            last = i == len(self.blocks) - 1
            x = block(x, bias, n_queries=n_out if last and not all_positions else length)
        y = self.head(self.norm(x))[..., 0]
        advice = self.cfg.route_advice * route_cost(obs[:, :, -1]) if self.cfg.route_advice else 0.0
        if not all_positions:
            return y.view(b, c) - advice
        if shared:
            y = torch.cat([y[:, None, : k - 1].expand(b, c, k - 1), y[:, k - 1 :, None]], dim=2)
        else:
            y = y.view(b, c, k)
        return torch.cat([y[..., :-1], (y[..., -1] - advice)[..., None]], dim=2)



def check_obs_shapes(cfg: ModelConfig, obs: torch.Tensor, pad_mask: torch.Tensor) -> tuple[int, int, int, int]:
    """(B, C, k, F) of an observation batch, or ValueError if it does not fit a Q-network built from cfg."""
    if obs.dim() != 4:
        raise ValueError(f"obs must be (B, C, k, F), got shape {tuple(obs.shape)}")
    b, c, k, f = obs.shape
    if k != cfg.history or f != cfg.n_features:
        raise ValueError(f"obs has k={k}, F={f} but the model was built for k={cfg.history}, F={cfg.n_features}")
    if tuple(pad_mask.shape) != (b, k):
        raise ValueError(f"pad_mask must be (B, k) = ({b}, {k}), got {tuple(pad_mask.shape)}")
    return b, c, k, f


def masked_argmax(q: torch.Tensor | np.ndarray, mask: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Index of the largest Q among valid candidates along the last axis (LongTensor of q's leading shape).

    Raises ValueError when a row has no valid candidate (there is nothing to choose).
    """
    q = torch.as_tensor(q)
    valid = torch.as_tensor(mask).to(torch.bool)
    if q.shape != valid.shape:
        raise ValueError(f"q {tuple(q.shape)} and mask {tuple(valid.shape)} must have the same shape")
    if not bool(valid.any(-1).all()):
        raise ValueError("masked_argmax: a row has no valid candidate")
    return q.masked_fill(~valid, float("-inf")).argmax(-1)


def select_subgoal(q: np.ndarray, mask: np.ndarray, prev: int | None, hysteresis: float = 0.15) -> int:
    """Act-time choice: masked argmax after adding ``hysteresis`` to the previous subgoal if it is still valid.

    An exact tie with the previous subgoal keeps it (commitment is the point of the bonus). Raises
    ValueError when no candidate is valid, when a valid candidate's Q is not finite, or on bad shapes.
    """
    q = np.asarray(q, dtype=np.float64)
    valid = np.asarray(mask).astype(bool)
    if q.ndim != 1 or valid.shape != q.shape:
        raise ValueError(f"q and mask must both be (C,), got {q.shape} and {valid.shape}")
    if not valid.any():
        raise ValueError("select_subgoal: no valid candidate")
    if not np.isfinite(q[valid]).all():
        raise ValueError(f"select_subgoal: non-finite Q for a valid candidate: {q[valid]}")
    scores = np.where(valid, q, -np.inf)
    if prev is not None:
        if not 0 <= prev < q.shape[0]:
            raise ValueError(f"select_subgoal: previous subgoal {prev} is not a candidate index (C={q.shape[0]})")
        if valid[prev]:
            scores[prev] += hysteresis
            if scores[prev] >= scores.max():
                return int(prev)
    return int(np.argmax(scores))


def double_dqn_target(
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
    next_mask: torch.Tensor,
    reward: torch.Tensor,
    discount: torch.Tensor,
    terminal: torch.Tensor,
) -> torch.Tensor:
    """y = R + gamma^tau (1 - terminal) Q_target(h', argmax_{valid i} Q_online(h', i)), shape (B,).

    A truncated transition is not terminal and bootstraps. A non-terminal next state without any valid
    candidate has nothing to bootstrap from; its bootstrap is 0 (the wire validator rejects such input, so
    this only keeps a malformed batch from producing NaN or inf).
    """
    valid = next_mask.to(torch.bool)
    best = next_q_online.masked_fill(~valid, float("-inf")).argmax(-1, keepdim=True)
    value = next_q_target.gather(-1, best).squeeze(-1)
    bootstrap = valid.any(-1) & ~terminal.to(torch.bool)
    return reward + discount * torch.where(bootstrap, value, torch.zeros_like(value))


_BATCH_SHAPES: dict[str, str] = {
    "obs": "BCkF", "obs_mask": "BC", "pad_mask": "Bk", "action": "B", "reward": "B", "discount": "B",
    "next_obs": "BCkF", "next_obs_mask": "BC", "next_pad_mask": "Bk", "terminal": "B",
}  # fmt: skip
"""The transition fields the target needs and their axes (wire layout, SPEC section 4)."""


def batch_to_tensors(batch: Mapping[str, np.ndarray | torch.Tensor], cfg: ModelConfig) -> dict[str, torch.Tensor]:
    """Check a transition batch and view it as tensors (float32 input is not copied).

    Masks and ``terminal`` become bool, ``action`` int64, the rest float32 (and must be finite). Other keys
    (``truncated``, ``priority``, replay indices) are ignored: a truncated transition is simply not
    terminal, so it bootstraps. Raises ValueError on an empty batch, non-finite values or an action out of
    range, naming the first field that is missing or has the wrong shape.
    """
    missing = [key for key in _BATCH_SHAPES if key not in batch]
    if missing:
        raise ValueError(f"transition batch lacks {missing}")
    t = {key: torch.as_tensor(batch[key]) for key in _BATCH_SHAPES}
    if t["obs"].dim() != 4:
        raise ValueError(f"transition batch: obs must be (B, C, k, F), got {tuple(t['obs'].shape)}")
    sizes = dict(zip("BCkF", t["obs"].shape, strict=True))
    if sizes["B"] == 0:
        raise ValueError("transition batch is empty")
    for key, axes in _BATCH_SHAPES.items():
        expected = tuple(sizes[a] for a in axes)
        if tuple(t[key].shape) != expected:
            raise ValueError(f"transition batch: {key} has shape {tuple(t[key].shape)}, expected {expected}")
    if (sizes["k"], sizes["F"]) != (cfg.history, cfg.n_features):
        raise ValueError(
            f"transition batch has k={sizes['k']}, F={sizes['F']}; the model expects k={cfg.history}, "
            f"F={cfg.n_features}"
        )
    out = {key: t[key].to(torch.bool) for key in ("obs_mask", "pad_mask", "next_obs_mask", "next_pad_mask", "terminal")}
    for key in ("obs", "next_obs", "reward", "discount"):
        out[key] = t[key].to(torch.float32)
        if not bool(torch.isfinite(out[key]).all()):
            raise ValueError(f"transition batch: {key} holds NaN or inf")
    out["action"] = t["action"].to(torch.int64)
    if not bool(((out["action"] >= 0) & (out["action"] < sizes["C"])).all()):
        raise ValueError(f"transition batch: action outside [0, {sizes['C']})")
    return out


@torch.no_grad()
def td_error_for_priorities(
    online: DTQN, batch: Mapping[str, np.ndarray | torch.Tensor], target: DTQN | None = None
) -> np.ndarray:
    """|y - Q_online(h, a)| per transition (B,) float32, the Ape-X initial priority an actor computes.

    Same target formula as the learner; with no target network at hand the online net plays both roles.
    Runs in eval mode (no dropout) and restores the nets' previous mode.
    """
    t = batch_to_tensors(batch, online.cfg)
    target = online if target is None else target
    modes = (online.training, target.training)
    online.eval()
    target.eval()
    try:
        b = t["action"].shape[0]
        q_all = online(torch.cat([t["obs"], t["next_obs"]]), torch.cat([t["pad_mask"], t["next_pad_mask"]]))
        next_q_target = q_all[b:] if target is online else target(t["next_obs"], t["next_pad_mask"])
        y = double_dqn_target(q_all[b:], next_q_target, t["next_obs_mask"], t["reward"], t["discount"], t["terminal"])
        q = q_all[:b].gather(1, t["action"][:, None]).squeeze(1)
    finally:
        online.train(modes[0])
        target.train(modes[1])
    return (y - q).abs().numpy().astype(np.float32, copy=False)


def model_to_dict(cfg: ModelConfig) -> dict[str, Any]:
    """The hyperparameters a weights message or checkpoint carries, so a receiver rebuilds the same net."""
    _validate_config(cfg)
    return {**dataclasses.asdict(cfg), "arch": ARCH_TAGS[cfg.arch]}


_ADDED_FIELDS = {"route_advice": 0.0}
"""Fields added after networks were published -> what a description without one meant (whatever the default)."""


def model_from_dict(d: Mapping[str, Any], expect: ModelConfig | None = None) -> ModelConfig:
    """Inverse of ``model_to_dict``.

    Raises ValueError on another architecture tag, missing or unknown fields, wrong types, impossible sizes,
    or (when ``expect``, the receiver's own config, is given) any field that differs from it.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"model description must be a map, got {type(d).__name__}")
    arch_of_tag = {tag: arch for arch, tag in ARCH_TAGS.items()}
    if d.get("arch") not in arch_of_tag:
        raise ValueError(f"model architecture {d.get('arch')!r} is none of this code's {sorted(arch_of_tag)}")
    given = {**_ADDED_FIELDS, **d, "arch": arch_of_tag[d["arch"]]}
    defaults = dataclasses.asdict(ModelConfig())
    missing, unknown = sorted(set(defaults) - set(given)), sorted(set(given) - set(defaults))
    if missing or unknown:
        raise ValueError(f"model description: missing fields {missing}, unknown fields {unknown}")
    for name, value in given.items():
        if isinstance(defaults[name], float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        else:
            ok = type(value) is type(defaults[name])
        if not ok:
            raise ValueError(f"model description: {name} = {value!r} is not a {type(defaults[name]).__name__}")
    cfg = ModelConfig(**{name: float(v) if isinstance(defaults[name], float) else v for name, v in given.items()})
    _validate_config(cfg)
    if expect is not None:
        diff = [
            f"{name}: received {getattr(cfg, name)!r}, expected {getattr(expect, name)!r}"
            for name in defaults
            if getattr(cfg, name) != getattr(expect, name)
        ]
        if diff:
            raise ValueError("model description does not match this process's model: " + "; ".join(diff))
    return cfg


def _validate_config(cfg: ModelConfig) -> None:
    if cfg.arch not in ARCH_TAGS:
        raise ValueError(f"unknown ModelConfig.arch {cfg.arch!r}; known: {', '.join(ARCH_TAGS)}")
    if min(cfg.n_features, cfg.history, cfg.d_model, cfg.n_layers, cfg.n_heads, cfg.dim_feedforward) < 1:
        raise ValueError(f"model sizes must be positive: {cfg}")
    # A weights message describes the network an actor builds: bound it, so no payload can stall one.
    limits = {"history": 64, "d_model": 1024, "n_heads": 64, "n_layers": 16, "dim_feedforward": 8192, "n_features": 256}
    too_big = {name: getattr(cfg, name) for name, top in limits.items() if getattr(cfg, name) > top}
    if too_big:
        raise ValueError(f"model sizes beyond the supported limits {limits}: {too_big}")
    try:
        width = len(feature_names(cfg.features))
    except ValueError as exc:
        raise ValueError(f"ModelConfig.features: {exc}") from None
    if width != cfg.n_features:
        raise ValueError(f"the {cfg.features!r} feature schema has {width} features, the model reads {cfg.n_features}")
    if cfg.arch == "dtqn" and cfg.d_model % cfg.n_heads:
        raise ValueError(f"d_model ({cfg.d_model}) must be divisible by n_heads ({cfg.n_heads})")
    if not 0.0 <= cfg.dropout < 1.0:
        raise ValueError(f"dropout must be in [0, 1), got {cfg.dropout}")
    if not 0.0 <= cfg.route_advice < math.inf:
        raise ValueError(f"route_advice must be finite and >= 0, got {cfg.route_advice}")
    if cfg.route_advice and (cfg.arch != "dtqn" or cfg.features not in ROUTE_SCHEMAS):
        raise ValueError(
            f"route-advice prices the candidates' routes: it needs the DTQN over a route schema {ROUTE_SCHEMAS}, "
            f"got arch {cfg.arch!r} over {cfg.features!r}"
        )
