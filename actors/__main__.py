"""`python -m actors`: run a method locally and print its metrics, or run training actors.

A learned policy (haven) without --checkpoint trains: N actors connect to the learner over Zenoh.
Anything else runs --episodes locally on evaluation maps and prints the SPEC section 5 metrics.
`python -m actors eval --help`: the evaluation protocol (every method on the same seeds, with CIs).
`python -m actors --bridge ros2 --help`: drive a ROS 2 robot or a Unity scene through Zenoh (docs/3d-transfer.md).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from actors.policies import is_subgoal_policy, make_policy
from actors.rollout import run_episode
from common.config import ActorConfig, ConfigError, parse_cli

LEARNED = ("haven", "haven-k1", "lstm", "lstm-mpc", "encomp")
"""Methods that need --checkpoint to run locally."""
ONLINE = ("haven", "haven-k1", "lstm", "lstm-mpc")
"""Learned methods that train through the actors (without --checkpoint); encomp trains offline (learner.cql)."""


def run_local(cfg: ActorConfig) -> list[dict[str, float]]:
    """Run cfg.episodes episodes of cfg.policy, printing a line per episode and a summary."""
    subgoal = is_subgoal_policy(cfg.policy)
    kwargs = {"checkpoint": cfg.checkpoint} if cfg.policy in LEARNED else {}
    policy = make_policy(cfg.policy, **kwargs)
    results = []
    start = time.perf_counter()
    for i in range(cfg.episodes):
        map_seed = cfg.map_seed_start + i
        render, video = (cfg.render or None, cfg.render_video or None) if i == 0 else (None, None)
        m = run_episode(policy, subgoal, cfg.env, map_seed, cfg.episode_seed, render, video)
        results.append(m)
        elapsed = time.perf_counter() - start
        eta = elapsed / (i + 1) * (cfg.episodes - i - 1)
        print(
            f"[{i + 1}/{cfg.episodes}] map {map_seed}: success {m['success']:.0f} collision {m['collision']:.0f} "
            f"path {m['path_length']:.1f} m exposure {m['exposure']:.2f} s clearance {m['min_clearance']:.2f} m "
            f"| {sum(r['steps'] for r in results) / elapsed:.0f} steps/s, ETA {eta:.0f} s",
            flush=True,
        )
    print(summary_line(cfg.policy, results))
    for what, path in (("rendered", cfg.render), ("animated", cfg.render_video)):
        if path:
            print(f"{what} the first episode to {path}")
    return results


def summary_line(policy: str, results: list[dict[str, float]]) -> str:
    def mean(key: str) -> float:
        vals = [r[key] for r in results if not math.isnan(r[key])]
        return float(np.mean(vals)) if vals else math.nan

    return (
        f"{policy}: {len(results)} episodes | success {mean('success'):.3f} | collision {mean('collision'):.3f} | "
        f"path {mean('path_length'):.1f} m | time to goal {mean('time_to_goal'):.1f} s | "
        f"exposure {mean('exposure'):.2f} s ({mean('exposure_fraction') * 100:.1f} %) | "
        f"min clearance {mean('min_clearance'):.2f} m"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--bridge"]:
        if argv[1:2] != ["ros2"]:
            print("error: --bridge takes 'ros2'", file=sys.stderr)
            return 2
        from actors.bridge.__main__ import main as bridge_main

        return bridge_main(argv[2:])
    if argv[:1] == ["eval"]:
        from actors.evaluate import main as eval_main

        return eval_main(argv[1:])
    try:
        cfg = parse_cli(ActorConfig, argv, __doc__)
        is_subgoal_policy(cfg.policy)
    except (ConfigError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if cfg.policy in LEARNED and not cfg.checkpoint:
        if cfg.policy not in ONLINE:
            print(f"error: {cfg.policy} needs --checkpoint (train it with python -m learner.cql)", file=sys.stderr)
            return 2
        from actors.actor import run_actors

        return run_actors(cfg)
    run_local(cfg)
    return 0


if __name__ == "__main__":
    sys.exit(main())
