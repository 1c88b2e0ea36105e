"""Learner speed on one core: Double-DQN updates/s of the project's DTQN vs a plain nn.TransformerEncoder.

    python bench/learner_throughput.py [--batch 64] [--k 3] [--rounds 5] [--updates 20]

All variants run in this process with torch.set_num_threads(1), interleaved round by round so machine noise
hits them alike; each figure is the median over rounds, counted per CPU second of this process (so other
load on the machine distorts the ratios far less) and per wall second. Batches use history_mode "chosen"
(the k-1 history positions are shared by the C = 9 candidates), as training does.

1. Updates/s at batch 64, C = 9, k = 3 (goal >= 30/s):
   - dtqn:          learner.dqn.DoubleDQN on common.model.DTQN, as the learner runs it;
   - dtqn-2B:       the same net, but the online current and next passes folded into one 2B forward
                    (why the update keeps them apart);
   - dtqn-tile:     the same update on batches whose histories differ per candidate (history_mode "tile"),
                    where the shared-prefix packing cannot apply;
   - plain:         the baseline: nn.TransformerEncoder (post-norm, the same causal + padding mask), C
                    sequences of k tokens per observation, a straightforward Double-DQN step, default Adam.
2. Act-time latency (CPU time): one observation (9, k, 16) -> Q (9,) -> subgoal, DTQN and the plain net.
Figures only, no assertions.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from common.config import DQNConfig, ModelConfig
from common.model import DTQN, batch_to_tensors, double_dqn_target, select_subgoal
from learner.dqn import DoubleDQN

C = 9


def make_batch(rng: np.random.Generator, b: int, k: int, shared: bool) -> dict[str, np.ndarray]:
    """A wire-layout batch: raw features in realistic ranges, front padding on a quarter of the rows."""
    lo = np.array([-5, -5, -1, -1, -20, -20, 0, -5, -5, -20, -20, 0, 0, 0, 0, 0], dtype=np.float32)
    hi = np.array([15, 15, 1, 1, 20, 20, 28, 15, 15, 20, 20, 28, 10, 28, 10, 1], dtype=np.float32)

    def histories() -> tuple[np.ndarray, np.ndarray]:
        obs = rng.uniform(lo, hi, size=(b, C, k, 16)).astype(np.float32)
        if shared:
            obs[:, :, :-1] = obs[:, :1, :-1]
        pad = np.ones((b, k), dtype=np.uint8)
        pad[: b // 4, : k - 1] = 0
        return obs * pad[:, None, :, None], pad

    obs, pad = histories()
    next_obs, next_pad = histories()
    mask = (rng.random((b, C)) < 0.6).astype(np.uint8)
    mask[:, -1] = 1
    return {
        "obs": obs, "obs_mask": mask, "pad_mask": pad, "action": np.full(b, C - 1, dtype=np.int64),
        "reward": rng.normal(size=b).astype(np.float32), "discount": np.full(b, 0.99**10, dtype=np.float32),
        "next_obs": next_obs, "next_obs_mask": mask.copy(), "next_pad_mask": next_pad,
        "terminal": (rng.random(b) < 0.05).astype(np.uint8), "truncated": np.zeros(b, dtype=np.uint8),
    }  # fmt: skip


class PlainDTQN(nn.Module):
    """The baseline: the same sizes as DTQN, built from stock nn.TransformerEncoder layers."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(cfg.n_features, cfg.d_model)
        self.position = nn.Parameter(torch.zeros(cfg.history, cfg.d_model))
        layer = nn.TransformerEncoderLayer(
            cfg.d_model, cfg.n_heads, cfg.dim_feedforward, cfg.dropout, batch_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.n_layers, enable_nested_tensor=False)
        self.head = nn.Linear(cfg.d_model, 1)
        self.n_heads = cfg.n_heads
        self.register_buffer("causal", torch.ones(cfg.history, cfg.history, dtype=torch.bool).tril())
        self.register_buffer("diagonal", torch.eye(cfg.history, dtype=torch.bool))

    def forward(self, obs: torch.Tensor, pad_mask: torch.Tensor) -> torch.Tensor:
        b, c, k, f = obs.shape
        x = self.embed(obs.reshape(b * c, k, f) / 10.0) + self.position
        # Causal AND (real key OR itself), per sequence and head: the plain causal mask plus a key-padding
        # mask leaves a padded query with no key at all, whose NaN then leaks into every later position.
        real = pad_mask.bool().repeat_interleave(c, 0)
        allowed = self.causal & (real[:, None, :] | self.diagonal)
        mask = torch.zeros(allowed.shape).masked_fill(~allowed, float("-inf")).repeat_interleave(self.n_heads, 0)
        h = self.encoder(x, mask=mask)
        return self.head(h[:, -1]).view(b, c)


def plain_update(
    net: PlainDTQN, target: PlainDTQN, optimizer: torch.optim.Optimizer, batch: dict[str, np.ndarray]
) -> None:
    """A straightforward Double-DQN step: three forwards, MSE, clip, Adam."""
    t = batch_to_tensors(batch, ModelConfig())
    q = net(t["obs"], t["pad_mask"]).gather(1, t["action"][:, None]).squeeze(1)
    with torch.no_grad():
        y = double_dqn_target(
            net(t["next_obs"], t["next_pad_mask"]), target(t["next_obs"], t["next_pad_mask"]),
            t["next_obs_mask"], t["reward"], t["discount"], t["terminal"],
        )  # fmt: skip
    loss = F.mse_loss(q, y)
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(net.parameters(), 10.0)
    optimizer.step()


def folded_update(learner: DoubleDQN, batch: dict[str, np.ndarray], weights: torch.Tensor) -> None:
    """DoubleDQN.update with the online current and next passes folded into one forward of 2B sequences."""
    t = batch_to_tensors(batch, learner.online.cfg)
    b = t["action"].shape[0]
    q_all = learner.online(torch.cat([t["obs"], t["next_obs"]]), torch.cat([t["pad_mask"], t["next_pad_mask"]]))
    q = q_all[:b].gather(1, t["action"][:, None]).squeeze(1)
    with torch.no_grad():
        next_q_target = learner.target(t["next_obs"], t["next_pad_mask"])
        y = double_dqn_target(
            q_all[b:].detach(), next_q_target, t["next_obs_mask"], t["reward"], t["discount"], t["terminal"]
        )
    loss = (weights * 0.5 * (y - q).square()).mean()
    learner.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    nn.utils.clip_grad_norm_(learner.online.parameters(), learner.cfg.grad_clip, foreach=True)
    learner.optimizer.step()


def rate(step: Callable[[], object], n: int) -> tuple[float, float]:
    """Calls of `step` per CPU second and per wall second over n calls (after one warm-up call)."""
    step()
    cpu, wall = time.process_time(), time.perf_counter()
    for _ in range(n):
        step()
    return n / (time.process_time() - cpu), n / (time.perf_counter() - wall)


def latency_us(step: Callable[[], object], n: int) -> float:
    """Median CPU time of one call of `step`, in microseconds."""
    for _ in range(20):
        step()
    times = []
    for _ in range(n):
        start = time.process_time()
        step()
        times.append(time.process_time() - start)
    return statistics.median(times) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=64, help="transitions per update")
    parser.add_argument("--k", type=int, default=3, help="history length")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (median reported)")
    parser.add_argument("--updates", type=int, default=20, help="updates per variant per round")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    cfg = ModelConfig(history=args.k)
    chosen = make_batch(rng, args.batch, args.k, shared=True)
    tile = make_batch(rng, args.batch, args.k, shared=False)
    weights = np.ones(args.batch, dtype=np.float32)

    learner = DoubleDQN(DTQN(cfg), DQNConfig(batch_size=args.batch))
    folded = DoubleDQN(DTQN(cfg), DQNConfig(batch_size=args.batch))
    plain = PlainDTQN(cfg)
    plain_target = copy.deepcopy(plain).requires_grad_(False)
    plain_optimizer = torch.optim.Adam(plain.parameters(), lr=1e-3)
    variants: dict[str, Callable[[], object]] = {
        "dtqn": lambda: learner.update(chosen, weights),
        "dtqn-2B": lambda: folded_update(folded, chosen, torch.from_numpy(weights)),
        "dtqn-tile": lambda: learner.update(tile, weights),
        "plain": lambda: plain_update(plain, plain_target, plain_optimizer, chosen),
    }
    cpu_rates: dict[str, list[float]] = {name: [] for name in variants}
    wall_rates: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, step in variants.items():
            per_cpu, per_wall = rate(step, args.updates)
            cpu_rates[name].append(per_cpu)
            wall_rates[name].append(per_wall)
    cpu = {name: statistics.median(r) for name, r in cpu_rates.items()}
    wall = {name: statistics.median(r) for name, r in wall_rates.items()}
    n_params = sum(p.numel() for p in learner.online.parameters())
    print(f"updates/s, batch {args.batch}, C = {C}, k = {args.k}, 1 thread, DTQN {n_params:,} params")
    print("  (per CPU second of this process, which other load distorts far less; wall-clock in parentheses)")
    for name in variants:
        print(
            f"  {name:10s} {cpu[name]:6.1f}/s  x{cpu[name] / cpu['plain']:.2f} vs plain"
            f"   ({wall[name]:5.1f}/s wall, x{wall[name] / wall['plain']:.2f})"
        )

    obs = chosen["obs"][:1]
    obs_mask, pad = chosen["obs_mask"][0], chosen["pad_mask"][:1]
    net, plain_eval = learner.online.eval(), plain.eval()

    def act(model: nn.Module) -> int:
        with torch.no_grad():
            q = model(torch.from_numpy(obs), torch.from_numpy(pad))[0].numpy()
        return select_subgoal(q, obs_mask, prev=0)

    dtqn_us = latency_us(lambda: act(net), 500)
    plain_us = latency_us(lambda: act(plain_eval), 500)
    print(f"act latency, one observation ({C}, {args.k}, 16) -> subgoal, median CPU time of 500")
    print(f"  dtqn       {dtqn_us:7.0f} us  x{plain_us / dtqn_us:.2f} faster than plain")
    print(f"  plain      {plain_us:7.0f} us")


if __name__ == "__main__":
    main()
