"""Act-time cost of a DTQN decision (batch 1) against torch's intra-op thread count, in this process.

    python bench/act_threads.py --checkpoint docs/results/networks/haven-im-rdemo10-seed0.pt

Every decision of a policy is one forward pass on a single observation: a few dozen small ops whose cost is
dispatch, not arithmetic. This times that pass on the observations the network meets when it drives (its
own episodes in its checkpoint's pipeline, collected first) with 1, 2, ... threads, interleaved round by
round so machine noise hits every setting alike, and prints the median and p95 per decision and each
setting's ratio to one thread. It backs the single thread that the acting loop, evaluation workers,
`python -m actors` and the bridge set (actors/policies/__init__.py, `act_single_threaded`).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from actors.env import HavenNavEnv
from actors.policies.haven import HavenPolicy
from actors.rollout import policy_env
from common.config import EnvConfig


def observations(policy: HavenPolicy, count: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The first ``count`` observations of the policy's own episodes on maps 0, 1, ... (episode seed 0)."""
    env = HavenNavEnv(policy_env(policy, EnvConfig()))
    seen: list[tuple[torch.Tensor, torch.Tensor]] = []
    map_seed = 0
    while len(seen) < count:
        obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": 0})
        done = False
        while not done and len(seen) < count:
            seen.append((torch.from_numpy(obs["obs"][None]), torch.from_numpy(obs["pad_mask"][None])))
            obs, _, terminated, truncated, info = env.step(policy.select(obs, info))
            done = terminated or truncated
        map_seed += 1
    return seen


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", required=True, help="a DTQN checkpoint (learner checkpoint.pt)")
    parser.add_argument("--decisions", type=int, default=400, help="observations timed per round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, nargs="+", default=sorted({1, 2, os.cpu_count() or 1}))
    args = parser.parse_args()
    torch.set_num_threads(1)
    policy = HavenPolicy(args.checkpoint)
    model, seen = policy.model, observations(policy, args.decisions)
    times: dict[int, list[float]] = {t: [] for t in args.threads}
    for _ in range(args.rounds):
        for threads in args.threads:
            torch.set_num_threads(threads)
            with torch.inference_mode():
                model(*seen[0])  # warm the dispatch path of this thread count
                for o, p in seen:
                    start = time.perf_counter()
                    model(o, p)
                    times[threads].append(time.perf_counter() - start)
    print(f"{len(seen)} decisions x {args.rounds} rounds, {os.cpu_count()} cores, checkpoint {args.checkpoint}")
    base = float(np.median(times[args.threads[0]]))
    for threads, t in times.items():
        med, p95 = float(np.median(t)), float(np.percentile(t, 95))
        print(f"threads {threads}: median {med * 1e3:.2f} ms, p95 {p95 * 1e3:.2f} ms per decision, "
              f"{med / base:.2f}x of {args.threads[0]} thread(s)")  # fmt: skip


if __name__ == "__main__":
    main()
