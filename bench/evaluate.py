"""Evaluation speed: episodes/s per method and the projected wall time of the full SPEC protocol.

    python bench/evaluate.py [--methods pf-fov vfh dwa greedy mppi] [--maps 10] [--episodes 2] [--workers 2]

For each method, a short run of the real tool (`actors.evaluate.evaluate`, spawned workers, fresh output
directory) on maps 0..maps-1 x episodes: the per-process episodes/s and low-level steps/s (from the
per-episode wall times the workers record), the run's measured throughput on the workers (pool start-up
included), and the projected wall time of the full protocol (100 x 50 = 5,000 episodes) on those workers.
As a yardstick measured in the same process: World.step alone, driven straight at the goal, in steps/s.
Goal (issue): the full protocol of one classical method in <= 10 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

from actors.evaluate import FULL_EPISODES, FULL_MAPS, EvalConfig, evaluate
from actors.world import World
from common.config import WorldConfig

FULL = FULL_EPISODES * (FULL_MAPS[1] - FULL_MAPS[0])
GOAL_MINUTES = 10.0


def world_steps_per_s(episodes: int = 5) -> float:
    """Yardstick: World.step alone, the agent driven straight at the goal (obstacle contacts included)."""
    steps, start = 0, time.perf_counter()
    for seed in range(episodes):
        world = World(WorldConfig(), seed, 0)
        while not world.done and world.t < 400:
            d = world.goal - world.position
            world.step(d / max(1e-9, float(np.hypot(*d))))
            steps += 1
    return steps / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=["pf-fov", "vfh", "dwa", "greedy", "mppi"])
    parser.add_argument("--maps", type=int, default=10, help="maps 0..N-1")
    parser.add_argument("--episodes", type=int, default=2, help="episodes per map")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--checkpoint", nargs="*", default=[], help="METHOD=PATH for learned methods")
    args = parser.parse_args()

    yardstick = world_steps_per_s()
    print(f"yardstick: World.step alone {yardstick:.0f} steps/s (one process)")
    print(f"{args.maps} maps x {args.episodes} episodes per method on {args.workers} spawned workers\n")
    header = (
        f"{'method':<10} {'ep/s wall':>10} {'ep/s CPU':>9} {'steps/s':>8} {'x world':>8} {'run ep/s':>9} "
        f"{'full wall':>10} {'full CPU':>9} {'<= 10 min':>9}"
    )
    print(header)
    print("-" * len(header))
    for method in args.methods:
        with tempfile.TemporaryDirectory() as out:
            cfg = EvalConfig(
                methods=(method,), maps=(0, args.maps), episodes=args.episodes, workers=args.workers, out=out,
                gallery_maps=(), progress=False, bootstrap_resamples=100,
                checkpoint=tuple(c for c in args.checkpoint if c.startswith(f"{method}=")),
            )
            try:
                report = evaluate(cfg)
            except ValueError as exc:  # ConfigError: e.g. a method whose module is not there yet
                print(f"{method:<10} skipped: {exc}")
                continue
        s = report.summaries[0]
        steps_s = s.steps / s.wall_s
        run_rate = s.episodes / report.wall_s
        # The full run amortizes the pool start-up, so project from the per-process rates on every worker.
        full_wall, full_cpu = (FULL / (rate * args.workers) / 60 for rate in (s.episodes_per_s, s.episodes_per_cpu_s))
        ok = "yes" if full_cpu <= GOAL_MINUTES else "NO"
        print(
            f"{method:<10} {s.episodes_per_s:>10.1f} {s.episodes_per_cpu_s:>9.1f} {steps_s:>8.0f} {steps_s / yardstick:>8.2f} "
            f"{run_rate:>9.1f} {full_wall:>10.1f} {full_cpu:>9.1f} {ok:>9}"
        )
    print(
        "\nep/s wall, ep/s CPU: one worker's episodes per second of wall clock and of CPU time (a core free of other "
        "work);\nsteps/s: one worker's low-level steps per wall second; x world: that relative to World.step alone;\n"
        "run ep/s: this short run's episodes / wall time on all workers (pool start-up included);\n"
        f"full wall, full CPU: minutes for {FULL} episodes at that rate x {args.workers} workers; <= 10 min judged on CPU time.\n"
        f"1-minute load average now: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (above the core count, wall figures are inflated)."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
