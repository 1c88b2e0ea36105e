"""What `route` would gain from knowing more: the enemies' future, or the path its tracker will take.

`route` (actors/policies/route.py) takes the candidate with the least via_seen + 0.1 via_time: the seconds
a straight route through the candidate would be seen, with the enemies on via_seen's heading hypotheses,
plus its time. The rollout oracle, which simulates the world, is seen less (docs/evaluation.md). This
prices the same candidates' routes in other ways, on the same (map, episode) units, and prints each one's
exposure and its paired difference to route's (map-bootstrap interval). A mode is a route and an enemy
model, `[imagined-]{true,sampled}`, or `imagined` alone:

- the route: straight, as via_seen's (`route`, `true`, `sampled`), or `imagined`: the tracker's own path,
  run in a clone of the world used for the agent alone (the robot's dynamics and map; each plan against
  the enemies moved on at constant velocity, never the clone's), for one decision period at the candidate
  and then at the goal, simulated for `--imagine-steps` steps and straight on at the speed cap after that;
- the enemies: via_seen's heading hypotheses (`route`, `imagined`); `true`: their true future (a clone of
  the world's enemies run on with the world's own generator: it knows the future noise; not deployable);
  `sampled`: `--samples` fresh-noise draws of the world's enemy dynamics (obstacle repulsion and wall
  bounces included), averaged, shared by the candidates: what the fair oracle knows of the enemies.

`features` is route over the `imagined` feature schema (actors/imagination.py): the tracker's path against
draws of the dynamics without any pymunk copy, as an actor computes it (`imagine_steps` and `imagine_draws`
from the config, not from --imagine-steps and --samples); its CPU figure beside route's is that feature's cost.

    python bench/route_knowledge.py --maps 0 40 --episodes 5 [--modes route true sampled imagined ...]

Each mode's CPU seconds per episode are printed beside its exposure; --profile plays the episodes in this
process under cProfile and prints where the time goes.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import multiprocessing as mp
import pstats
import time

import numpy as np

from actors.env import HavenNavEnv
from actors.evaluate import paired_difference
from actors.policies.route import RoutePolicy
from actors.tracker import HidingTracker
from common.config import EnvConfig
from common.features import VIA_SEEN, VIA_TIME, VIA_TIMES, via_hypotheses, via_routes
from common.geometry import EnemyState, seen_by

TIMES = np.asarray(VIA_TIMES)
STEP = TIMES[1] - TIMES[0]
HORIZON_STEPS = int(round(TIMES[-1] / EnvConfig().world.dt))
"""The steps of the 15 s horizon: the whole imagined path is simulated."""
W_TIME = RoutePolicy().w_time
"""route's weight of the route's time to the goal (its default)."""
MODES = ("route", "true", "sampled", "imagined", "imagined-true", "imagined-sampled", "features")


def enemy_future(world, rng) -> list[EnemyState]:
    """The enemies at TIMES in a clone of `world` stepped with `rng` (None: a copy of the world's own)."""
    clone = world.clone(rng)
    at = set(np.round(TIMES / world.cfg.dt).astype(int).tolist())
    states = []
    for k in range(1, max(at) + 1):
        clone._move_enemies()  # the world's own enemy dynamics, without moving the agent
        if k in at:
            states.append(EnemyState(clone.enemy_pos.copy(), clone.enemy_heading.copy(), world.enemy_aperture,
                                     world.cfg.fov_range, world.cfg.ring_range))  # fmt: skip
    return states


def enemy_futures(world, mode: str, samples: int, fresh: np.random.Generator) -> list[list[EnemyState]]:
    """The enemy futures a `true` or `sampled` mode prices against: the true one, or `samples` draws."""
    if mode.endswith("true"):
        return [enemy_future(world, None)]
    return [enemy_future(world, np.random.default_rng(fresh.integers(2**63))) for _ in range(samples)]


def priced_on(states: list[EnemyState], points: np.ndarray, arrive: np.ndarray, obstacles) -> np.ndarray:
    """Seconds seen along each route (C, T, 2) by enemies at `states` (one per time), before arriving."""
    seen = np.zeros(len(points))
    for j, enemies in enumerate(states):
        seen += seen_by(points[:, j], enemies, obstacles).any(axis=1) * (TIMES[j] <= arrive) * STEP
    return seen


def imagined_route(env: HavenNavEnv, tracker: HidingTracker, c: int, hold: int, steps: int) -> tuple[np.ndarray, float]:
    """(T, 2) the agent's positions at TIMES when the tracker drives at candidate c for `hold` steps,
    then at the goal, in a clone of the world used for the agent alone, for `steps` steps and straight at
    the speed cap after that; and the arrival time (past the horizon: the straight distance left)."""
    world = env.world
    cfg = world.cfg
    clone = world.clone(np.random.default_rng(0))
    enemies, velocity = world.enemies, world.enemy_velocity
    every = int(round(STEP / cfg.dt))
    points, arrive = [], None
    simulated = min(steps, HORIZON_STEPS)
    for k in range(1, simulated + 1):
        if arrive is None:
            aim = env.cands.approach[c] if k <= hold else np.asarray(world.goal, float)
            moved = EnemyState(enemies.pos + velocity * (k - 1) * cfg.dt, enemies.heading, enemies.aperture,
                               enemies.fov_range, enemies.ring_range)  # fmt: skip
            v = tracker.steer(cfg, clone.obstacles, clone.t, clone.position, clone.velocity, aim, moved, velocity)
            clone.step(tracker.dynamics.command(v, clone.velocity))
            if clone.done:
                arrive = k * cfg.dt
        if k % every == 0:
            points.append(clone.position.copy())
    if arrive is None:  # straight on at the speed cap from where the imagined run stopped
        t0, start = simulated * cfg.dt, clone.position
        rest = np.asarray(world.goal, float) - start
        left = float(np.hypot(*rest))
        for t in TIMES[len(points):]:
            points.append(start + rest * min(cfg.v_max * (t - t0), left) / max(left, 1e-9))
        arrive = t0 + left / cfg.v_max
    points += [clone.position.copy()] * (len(TIMES) - len(points))  # arrived: it stays at the goal
    return np.array(points), arrive


def episode(task: tuple[str, int, int, int, int]) -> dict:
    mode, map_seed, episode_seed, samples, imagine = task
    cpu = time.process_time()
    cfg = EnvConfig()  # every mode reads the lookahead schema (route's), but `features` the imagined one
    cfg.candidates = dataclasses.replace(cfg.candidates, features="imagined" if mode == "features" else "lookahead")
    env = HavenNavEnv(cfg)
    obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
    fresh = np.random.default_rng([map_seed, episode_seed, 99])
    tracker = HidingTracker(cfg.hiding)
    via = via_hypotheses(cfg.world.enemy_turn_std, cfg.world.dt)
    done = False
    while not done:
        world, now = env.world, obs["obs"][:, -1].copy()
        valid = obs["obs_mask"].astype(bool)
        if mode in ("route", "features"):
            seen = now[:, VIA_SEEN]
        elif mode.startswith("imagined"):
            hold = cfg.candidates.decision_steps
            routes = [imagined_route(env, tracker, c, hold, imagine) for c in np.flatnonzero(valid)]
            points, arrive = np.stack([r[0] for r in routes]), np.array([r[1] for r in routes])
            seen = np.zeros(len(valid))
            if mode != "imagined":
                futures = enemy_futures(world, mode, samples, fresh)
                seen[valid] = np.mean([priced_on(f, points, arrive, world.obstacles) for f in futures], axis=0)
            elif world.enemies.count:
                chance = via.seen_chance(points, world.enemies, world.enemy_velocity, world.obstacles)
                seen[valid] = (chance * (TIMES[None] <= arrive[:, None])).sum(axis=1) * STEP
            now[valid, VIA_TIME] = arrive
        else:
            points, arrive = via_routes(world.xy, world.goal, env.cands.approach, world.cfg.v_max,
                                        cfg.candidates.decision_steps * world.cfg.dt)  # the features' routes
            futures = enemy_futures(world, mode, samples, fresh)
            seen = np.mean([priced_on(f, points, arrive, world.obstacles) for f in futures], axis=0)
        cost = np.where(valid, seen + W_TIME * now[:, VIA_TIME], np.inf)
        obs, _, terminated, truncated, info = env.step(int(np.argmin(cost)))
        done = terminated or truncated
    metrics = info["episode_metrics"]
    return {"mode": mode, "map_seed": map_seed, "episode_seed": episode_seed, "exposure": metrics["exposure"],
            "success": metrics["success"], "cpu_s": time.process_time() - cpu}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, nargs=2, default=(0, 40), metavar=("START", "STOP"))
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--samples", type=int, default=1, help="draws of the enemy dynamics in the sampled modes (default 1)")
    parser.add_argument(
        "--imagine-steps", type=int, default=HORIZON_STEPS,
        help=f"steps the imagined path is simulated before it goes straight on (default {HORIZON_STEPS}: all 15 s)",
    )  # fmt: skip
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--profile", action="store_true", help="run in this process under cProfile and print where the time goes")
    args = parser.parse_args(argv)
    if args.imagine_steps < 1:
        parser.error(f"--imagine-steps must be at least 1, got {args.imagine_steps}")
    if args.samples < 1:
        parser.error(f"--samples must be at least 1, got {args.samples}")
    modes = ["route", *[m for m in args.modes if m != "route"]]
    tasks = [(mode, m, e, args.samples, args.imagine_steps) for m in range(*args.maps) for e in range(args.episodes) for mode in modes]
    start = time.perf_counter()
    if args.profile:
        profiler = cProfile.Profile()
        rows = profiler.runcall(lambda: [episode(task) for task in tasks])
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(25)
    else:
        with mp.get_context("spawn").Pool(args.workers) as pool:
            rows = pool.map(episode, tasks, chunksize=2)
    by_mode = {mode: [r for r in rows if r["mode"] == mode] for mode in modes}
    workers = "1 process, profiled" if args.profile else f"{args.workers} workers"
    print(f"{len(tasks) // len(modes)} units per mode, {time.perf_counter() - start:.0f} s on {workers}")
    route_cpu = np.mean([r["cpu_s"] for r in by_mode["route"]])
    for mode in modes:
        exposure = np.mean([r["exposure"] for r in by_mode[mode]])
        success = np.mean([r["success"] for r in by_mode[mode]])
        cpu = np.mean([r["cpu_s"] for r in by_mode[mode]])
        line = f"  {mode:<16} exposure {exposure:.3f} s  success {success:.3f}  CPU {cpu:.2f} s/episode ({cpu / route_cpu:.1f}x route)"
        if mode != "route":
            d = paired_difference(by_mode[mode], by_mode["route"], 2000, 0)
            line += f"  minus route {d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}]"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
