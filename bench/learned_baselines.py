"""Figures for the learned baselines (docs/learned-baselines.md), each against its HAVEN counterpart run in the
same process: act-time forward and learner update of the LSTM Q-network vs the DTQN, the heading env vs
HavenNav (random actions), and the offline CQL update rate.

    python bench/learned_baselines.py
"""

from __future__ import annotations

import time

import numpy as np
import torch

from actors.env import HavenNavEnv
from actors.heading_env import HeadingNavEnv
from common.config import DQNConfig, EnvConfig, ModelConfig
from common.lstm_model import EnCoMPQNetwork
from common.networks import build_model
from learner import cql
from learner.dqn import DoubleDQN


def per_call(fn, n: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def transition_batch(rng: np.random.Generator, b: int) -> dict[str, np.ndarray]:
    obs = rng.uniform(-5, 15, (b, 9, 3, 16)).astype(np.float32)
    obs[:, :, :-1] = obs[:, :1, :-1]  # history mode "chosen": the history is shared by the candidates
    ones = np.ones((b, 9), np.uint8)
    return {"obs": obs, "obs_mask": ones, "pad_mask": np.ones((b, 3), np.uint8), "action": rng.integers(0, 9, b),
            "reward": rng.normal(size=b).astype(np.float32), "discount": np.full(b, 0.9, np.float32),
            "next_obs": obs.copy(), "next_obs_mask": ones, "next_pad_mask": np.ones((b, 3), np.uint8),
            "terminal": np.zeros(b, np.uint8)}  # fmt: skip


def env_steps_per_s(env, episodes: int = 3) -> float:
    steps, start = 0, time.perf_counter()
    for ep in range(episodes):
        rng = np.random.default_rng(ep)
        obs, _ = env.reset(options={"map_seed": ep, "episode_seed": 0})
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(int(rng.choice(np.flatnonzero(obs["obs_mask"]))))
            steps += info["tau"]
            done = terminated or truncated
    return steps / (time.perf_counter() - start)


def main() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    one = transition_batch(rng, 1)
    batch = transition_batch(rng, 64)
    act, update = {}, {}
    for arch in ("dtqn", "lstm"):
        torch.manual_seed(0)
        net = build_model(ModelConfig(arch=arch)).eval()
        obs, pad = torch.from_numpy(one["obs"]), torch.from_numpy(one["pad_mask"])
        with torch.inference_mode():
            act[arch] = per_call(lambda: net(obs, pad), 2000)
        dqn = DoubleDQN(build_model(ModelConfig(arch=arch)), DQNConfig())
        weights = np.ones(64, np.float32)
        update[arch] = per_call(lambda: dqn.update(batch, weights), 200)
        params = sum(p.numel() for p in net.parameters())
        print(f"{arch}: {params} parameters | act-time forward (1 obs) {act[arch] * 1e6:.0f} us | "
              f"update (B=64) {update[arch] * 1e3:.1f} ms = {1 / update[arch]:.0f} updates/s")
    print(f"lstm / dtqn: act-time {act['lstm'] / act['dtqn']:.2f}x, update {update['lstm'] / update['dtqn']:.2f}x")
    heading, haven = env_steps_per_s(HeadingNavEnv(EnvConfig())), env_steps_per_s(HavenNavEnv(EnvConfig()))
    print(f"heading env {heading:.0f} low-level steps/s, HavenNav (potential field) {haven:.0f}: ratio {heading / haven:.2f}")
    n = 20_000
    state = rng.uniform(-5, 15, (n, 9, 16)).astype(np.float32)
    data = cql.HeadingDataset({"state": state, "mask": np.ones((n, 9), np.uint8), "action": rng.integers(0, 8, n),
                               "reward": np.zeros(n, np.float32), "discount": np.full(n, 0.9, np.float32),
                               "next_state": state.copy(), "next_mask": np.ones((n, 9), np.uint8),
                               "terminal": np.zeros(n, np.uint8)}, n, 0)  # fmt: skip
    trainer, sample_rng = cql.CQL(EnCoMPQNetwork(), cql.CQLConfig()), np.random.default_rng(1)
    step = per_call(lambda: trainer.update(data.sample(sample_rng, 256)), 200)
    print(f"CQL update (B=256, 2 x 256 MLP): {step * 1e3:.1f} ms = {1 / step:.0f} updates/s")


if __name__ == "__main__":
    main()
