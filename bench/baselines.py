"""The classical baselines' speed, and the tuning sweeps behind their defaults (docs/baselines.md).

    python bench/baselines.py [--map-seed 1000] [--episode-seed 0]
        per-call command() time (median and p95 wall, median CPU) of VFH+, DWA, greedy and MPPI on one
        default map (6 obstacles, 5 enemies) over one full episode each, and episodes/s of that episode
        loop. The world's own step and HAVEN's potential-field command run in the same process as the
        yardsticks. Goals: VFH+ <= 0.5 ms, DWA <= 1 ms, MPPI <= 5 ms at 64 x 5.

    python bench/baselines.py --tune dwa --grid w_speed=0.5,1 clearance_cap=0.5,1 [--maps 1000-1019]
        [--episode-seeds 0,1] [--jobs 2]
        every combination of the grid on the tuning maps (never 0..99, the evaluation seeds), ranked by
        success, then collision rate, then exposure.
"""

from __future__ import annotations

import argparse
import ast
import itertools
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from actors.policies import make_policy
from actors.policies.base import run_low_level
from actors.world import World
from common.config import WorldConfig

BASELINES = ("vfh", "dwa", "greedy", "mppi")
EVALUATION_MAPS = range(0, 100)


def timed_episode(name: str, map_seed: int, episode_seed: int) -> tuple[np.ndarray, np.ndarray, float, int]:
    """One episode of a method: per-call command() wall and CPU seconds, the episode's wall time, its steps.

    CPU time (this thread's) is what a free core would take; wall time includes other processes' load."""
    world = World(WorldConfig(), map_seed, episode_seed)
    policy = make_policy(name)
    wall, cpu = [], []
    start = time.perf_counter()
    policy.reset(world)
    while not world.done:
        t0, c0 = time.perf_counter(), time.thread_time()
        u = policy.command(world)
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
        world.step(u)
    return np.array(wall), np.array(cpu), time.perf_counter() - start, world.t


def world_step_seconds(map_seed: int, episode_seed: int, steps: int = 300) -> np.ndarray:
    """Per-step seconds of World.step alone, driven straight at the goal."""
    world = World(WorldConfig(), map_seed, episode_seed)
    out = []
    while not world.done and len(out) < steps:
        u = 2.0 * (world.goal - world.position) / max(1e-9, float(np.hypot(*(world.goal - world.position))))
        t0 = time.perf_counter()
        world.step(u)
        out.append(time.perf_counter() - t0)
    return np.array(out)


def bench(map_seed: int, episode_seed: int) -> None:
    goals = {"vfh": 0.5, "dwa": 1.0, "greedy": math.nan, "mppi": 5.0}
    step = world_step_seconds(map_seed, episode_seed)
    pf_calls, _, _, _ = timed_episode("pf-fov", map_seed, episode_seed)
    step_ms, pf_ms = np.median(step) * 1e3, np.median(pf_calls) * 1e3
    load = os.getloadavg()[0]
    print(f"map {map_seed}, episode {episode_seed}: 6 obstacles, 5 enemies (defaults); load average {load:.1f}")
    print(f"yardsticks: World.step median {step_ms:.3f} ms; PF-FoV command median {pf_ms:.3f} ms")
    columns = ("median ms", "p95 ms", "CPU ms", "goal ms", "x step", "x PF", "steps", "episodes/s", "steps/s")
    print(f"{'method':8s} " + " ".join(f"{c:>{max(6, len(c))}s}" for c in columns))
    for name in BASELINES:
        calls, cpu, wall, steps = timed_episode(name, map_seed, episode_seed)
        med, p95, cpu_med = np.median(calls) * 1e3, np.percentile(calls, 95) * 1e3, np.median(cpu) * 1e3
        goal = f"{goals[name]:.1f}" if math.isfinite(goals[name]) else "-"
        print(
            f"{name:8s} {med:9.3f} {p95:6.3f} {cpu_med:6.3f} {goal:>7s} {med / step_ms:6.2f} {med / pf_ms:6.2f} "
            f"{steps:6d} {1.0 / wall:10.2f} {steps / wall:7.0f}"
        )


def _parse_range(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def _parse_grid(items: list[str]) -> list[dict[str, Any]]:
    axes = []
    for item in items:
        key, _, values = item.partition("=")
        if not values:
            raise SystemExit(f"grid entry {item!r} is not name=v1,v2,...")
        axes.append([(key, ast.literal_eval(v)) for v in _split_values(values)])
    return [dict(combo) for combo in itertools.product(*axes)] or [{}]


def _split_values(text: str) -> list[str]:
    """Split on commas outside brackets, so tuple values like (5,2,2) stay whole."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch in "([") - (ch in ")]")
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    return out + [cur]


def _episode(args: tuple[str, dict[str, Any], int, int]) -> dict[str, float]:
    name, params, map_seed, episode_seed = args
    return run_low_level(World(WorldConfig(), map_seed, episode_seed), make_policy(name, **params))


def tune(name: str, grid: list[dict[str, Any]], maps: list[int], episode_seeds: list[int], jobs: int) -> None:
    if set(maps) & set(EVALUATION_MAPS):
        raise SystemExit("maps 0..99 are the evaluation seeds; tune on others (1000-1019)")
    for params in grid:  # fail here, with the culprit named, rather than inside a worker
        try:
            make_policy(name, **params)
        except (TypeError, ValueError) as exc:
            raise SystemExit(f"{name} does not take {params}: {exc}") from None
    tasks = [(name, p, m, e) for p in grid for m in maps for e in episode_seeds]
    n = len(maps) * len(episode_seeds)
    start = time.perf_counter()
    with ProcessPoolExecutor(jobs) as pool:
        results = list(pool.map(_episode, tasks, chunksize=4))
    rows = []
    for i, params in enumerate(grid):
        rs = results[i * n : (i + 1) * n]

        def mean(key: str, rs=rs) -> float:
            vals = [r[key] for r in rs if not math.isnan(r[key])]
            return float(np.mean(vals)) if vals else math.nan

        se = float(np.std([r["exposure"] for r in rs], ddof=1) / math.sqrt(len(rs))) if len(rs) > 1 else math.nan
        rates = [mean(k) for k in ("success", "collision", "exposure")]
        rows.append((params, *rates, se, mean("path_length"), mean("time_to_goal")))
    rows.sort(key=lambda r: (-r[1], r[2], r[3]))
    print(f"{name}: {len(grid)} settings x {n} episodes (maps {maps[0]}-{maps[-1]}, episode seeds {episode_seeds}), "
          f"{time.perf_counter() - start:.0f} s")
    print("| params | success | collision | exposure (s) +- s.e. | path (m) | time to goal (s) |")
    print("|---|---|---|---|---|---|")
    for params, succ, coll, expo, se, path, ttg in rows:
        text = ", ".join(f"{k}={v}" for k, v in params.items()) or "defaults"
        print(f"| {text} | {succ:.3f} | {coll:.3f} | {expo:.2f} +- {se:.2f} | {path:.1f} | {ttg:.1f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--map-seed", type=int, default=1000)
    parser.add_argument("--episode-seed", type=int, default=0)
    parser.add_argument("--tune", choices=BASELINES + ("pf-fov",), help="sweep this method's parameters")
    parser.add_argument("--grid", nargs="*", default=[], help="name=v1,v2 ... (Python literals)")
    parser.add_argument("--maps", default="1000-1019")
    parser.add_argument("--episode-seeds", default="0")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if args.tune:
        tune(args.tune, _parse_grid(args.grid), _parse_range(args.maps), _parse_range(args.episode_seeds), args.jobs)
    else:
        bench(args.map_seed, args.episode_seed)
    return 0


if __name__ == "__main__":
    sys.exit(main())
