"""Speed of the 2D world on one core: low-level steps per second and the cost of a visibility polygon.

    python bench/world.py [--episodes 8] [--repeats 3] [--obstacles 6] [--enemies 5] [--polygons 400] [--no-tiers]

Loops (each on evaluation-style maps, fixed seeds, resets included; exposure is checked every step):
- world floor: `World.step` with the agent standing still, 150 steps per episode (integrator, pymunk,
  enemies, exposure, metrics: what every method pays);
- pf-fov: the PF + predicted-FoV baseline (the world plus HAVEN's controller every step);
- hiding: the world plus the default's hiding tracker (actors/tracker.py) every step, aimed at the goal;
- env: `HavenNavEnv` in the default pipeline (hiding tracker; the paper's candidates, exposure features and
  history every H = 8 steps) and in the paper's (potential field; visibility polygons, candidates, features and
  history every H = 20 steps), always choosing the goal, and choosing uniformly among the valid candidates
  (what a training actor at epsilon 1 does).
- env drift-features: the default pipeline with the exposure features predicted along the tracker's heading
  hypotheses (`--actor.env.candidates.feature-heading-spread -1 0 1`), with its ratio to the default's.
Per tier (common/world_presets.py, docs/tiers.md): the world floor, pf-fov, the hiding tracker and the env's
default pipeline choosing uniformly, in each tier's own world (its counts, not --obstacles/--enemies), with
the ratio to the default tier's figure. Each figure is the best of --repeats runs, as CPU time of this process (`time.process_time`, robust to other
load on a shared machine) and as wall time. Ratios are against the world floor measured in the same process.

Exposure and clearance kernels: the compiled `HeadingHypotheses.seen_chance` (the hiding tracker's exposure
test, numba) and `Clearance` on the tracker's own queries (its fan's rollout points at the tested times, on
snapshots of evaluation episodes), each against the straightforward vectorized numpy construction run in the
same process (sector-or-ring test, then every segment against every edge; signed distance to every edge),
with whether the two agree.

Visibility polygon: median time of one `visibility_polygon` call over random enemy poses, the per-polygon
time of the batched `visibility_polygons`, and, as the baseline in the same process, the straightforward
construction (ray-cast sector polygon and ring polygon, repaired, then united) with the mean relative area
difference between the two.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import shapely
from shapely.geometry import Polygon

from actors.env import HavenNavEnv
from actors.policies._planning import Clearance
from actors.policies.pf_fov import PotentialFieldPolicy
from actors.tracker import HidingTracker
from actors.world import World
from common.config import EnvConfig, paper_env, with_world
from common.world_presets import TIERS
from common.geometry import (
    EnemyState,
    cast_rays,
    segments_blocked,
    visibility_polygon,
    visibility_polygons,
    visibility_union,
)

ACTOR_GOAL = 2_000
"""Low-level steps/s per core a training actor must keep in the default pipeline (30 minutes of data)."""
POLYGON_GOAL_MS = 0.3


def best_rate(loop: Callable[[], int], repeats: int) -> tuple[float, float]:
    """(steps per CPU second, steps per wall second), each the best over `repeats` runs of `loop`."""
    cpu, wall = 0.0, 0.0
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        steps = loop()
        c1, w1 = time.process_time(), time.perf_counter()
        cpu = max(cpu, steps / max(c1 - c0, 1e-9))
        wall = max(wall, steps / max(w1 - w0, 1e-9))
    return cpu, wall


def world_floor(cfg: EnvConfig, episodes: int, steps_per_episode: int = 150) -> int:
    zero = np.zeros(2)
    for map_seed in range(episodes):
        world = World(cfg.world, map_seed, 0)
        for _ in range(steps_per_episode):
            world.step(zero)
    return episodes * steps_per_episode


def pf_fov(cfg: EnvConfig, episodes: int) -> int:
    steps = 0
    policy = PotentialFieldPolicy(cfg.controller)
    for map_seed in range(episodes):
        world = World(cfg.world, map_seed, 0)
        policy.reset(world)
        while not world.done:
            world.step(policy.command(world))
        steps += world.t
    return steps


def hiding(cfg: EnvConfig, episodes: int) -> int:
    steps = 0
    for map_seed in range(episodes):
        world = World(cfg.world, map_seed, 0)
        tracker = HidingTracker(cfg.hiding)
        while not world.done:
            world.step(tracker(world, world.goal))
        steps += world.t
    return steps


def env_loop(cfg: EnvConfig, episodes: int, uniform: bool) -> tuple[int, int]:
    """Episodes of the env choosing the goal, or uniformly among valid candidates (seeded)."""
    env = HavenNavEnv(cfg)
    rng = np.random.default_rng(0)
    steps = decisions = 0
    for map_seed in range(episodes):
        obs, _ = env.reset(options={"map_seed": map_seed, "episode_seed": 0})
        done = False
        while not done:
            action = int(rng.choice(np.flatnonzero(obs["obs_mask"]))) if uniform else 0
            obs, _, terminated, truncated, info = env.step(action)
            steps += info["tau"]
            decisions += 1
            done = terminated or truncated
    return steps, decisions


def reference_polygon(pos, heading, aperture, fov_range, ring_range, edges, n_rays) -> Polygon:
    """The straightforward construction: a ray-cast sector polygon (apex at the enemy) and a ray-cast ring
    polygon, each repaired, then united."""
    sector_angles = heading + np.linspace(-aperture / 2, aperture / 2, n_rays)
    ring_angles = np.linspace(-np.pi, np.pi, max(n_rays // 4, 16), endpoint=False)
    sector_d = cast_rays(pos, sector_angles, fov_range, edges)
    ring_d = cast_rays(pos, ring_angles, ring_range, edges)
    sector_pts = pos + sector_d[:, None] * np.stack([np.cos(sector_angles), np.sin(sector_angles)], axis=1)
    ring_pts = pos + ring_d[:, None] * np.stack([np.cos(ring_angles), np.sin(ring_angles)], axis=1)
    sector = Polygon(np.vstack([pos[None], sector_pts])).buffer(0)
    return shapely.union(sector, Polygon(ring_pts).buffer(0))


def poses(cfg: EnvConfig, count: int) -> list[tuple[World, EnemyState]]:
    """`count` enemy snapshots: a few maps, enemies walked on between snapshots."""
    out = []
    per_map = 20
    for map_seed in range((count + per_map - 1) // per_map):
        world = World(cfg.world, map_seed, 1)
        for _ in range(per_map):
            for _ in range(8):
                world.step(np.zeros(2))
            out.append((world, world.enemies))
    return out[:count]


def timed(fn: Callable[[], object]) -> tuple[object, float, float]:
    """(result, wall seconds, CPU seconds) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w0, time.process_time() - c0


def numpy_seen_chance(hypotheses, points: np.ndarray, enemies: EnemyState, velocity: np.ndarray, edges) -> np.ndarray:
    """`HeadingHypotheses.seen_chance` as vectorized numpy: every track's sector-or-ring test at once, then
    the pairs in view against every edge."""
    drift, walk = hypotheses.drift, hypotheses.walk  # (T, J), (T, J, 2)
    T, J, M = len(drift), drift.shape[1], enemies.count
    heading = enemies.heading[None, :, None] + drift[:, None, :]  # (T, M, J)
    ux, uy = (velocity * hypotheses.dt).T[:, None, :, None]
    wx, wy = walk[:, None, :, 0], walk[:, None, :, 1]
    tracks = enemies.pos[None, :, None] + np.stack([ux * wx - uy * wy, uy * wx + ux * wy], axis=-1)  # (T, M, J, 2)
    rel = points[:, :, None, None] - tracks[None]  # (K, T, M, J, 2)
    dist = np.hypot(rel[..., 0], rel[..., 1])
    along = rel[..., 0] * np.cos(heading) + rel[..., 1] * np.sin(heading)
    cos_half = np.cos(np.asarray(enemies.aperture, dtype=float) / 2)[None, None, :, None]
    in_view = ((dist <= enemies.fov_range) & (along >= dist * cos_half)) | (dist <= enemies.ring_range)
    k, t, m, j = np.nonzero(in_view)
    seen = np.zeros_like(in_view)
    seen[k, t, m, j] = ~segments_blocked(tracks[t, m, j], points[k, t], edges)
    return 1.0 - np.prod(1.0 - seen.sum(axis=3) / J, axis=2)


def bench_kernels(cfg: EnvConfig, count: int) -> None:
    """The compiled exposure test and clearance against numpy, on the hiding tracker's own queries."""
    tracker = HidingTracker(cfg.hiding)
    times: dict[str, list[float]] = {
        key: [] for key in ("seen compiled", "seen numpy", "clearance compiled", "clearance numpy")
    }
    agree, worst = True, 0.0
    for world, enemies in poses(cfg, count):
        tracker.bind(cfg.world, world.obstacles)
        # The fan's rollout points from a standstill at a random point: what one planning step tests.
        rng = np.random.default_rng(len(times["seen numpy"]))
        start = rng.uniform(-4.0, 14.0, 2)
        v = tracker.fan[:, None, :] * (1 - tracker.lag)
        points = start + tracker.dt * np.cumsum(v, axis=1)
        tested, near = points[:, tracker.exposure_index], points[:, : tracker.contact_steps]
        hyp, vel, edges = tracker.hypotheses, world.enemy_velocity, world.obstacle_edges
        fast, _, c_fast = timed(lambda: hyp.seen_chance(tested, enemies, vel, edges))
        ref, _, c_ref = timed(lambda: numpy_seen_chance(hyp, tested, enemies, vel, edges))
        agree &= bool(np.array_equal(fast, ref))
        gap, _, g_fast = timed(lambda: tracker.clearance(near))
        flat = near.reshape(-1, 2)
        full, _, g_ref = timed(lambda: np.minimum(world.obstacles.signed_distance(flat), tracker.clearance.walls(flat)))
        worst = max(worst, float(np.abs(gap.ravel() - full).max()))
        for key, value in zip(times, (c_fast, c_ref, g_fast, g_ref), strict=True):
            times[key].append(value)
    med = {k: statistics.median(v) * 1e6 for k, v in times.items()}
    print(f"hiding tracker's kernels, median us CPU per planning step ({count} snapshots, a fan of {len(tracker.fan)}):")
    print(
        f"  exposure (heading hypotheses)  compiled {med['seen compiled']:7.1f} | numpy {med['seen numpy']:7.1f}   "
        f"{med['seen numpy'] / med['seen compiled']:.1f}x, bit for bit: {'yes' if agree else 'NO'}"
    )
    print(
        f"  clearance                      compiled {med['clearance compiled']:7.1f} | "
        f"numpy {med['clearance numpy']:7.1f}   "
        f"{med['clearance numpy'] / med['clearance compiled']:.1f}x, largest difference {worst:.1e} m"
    )


def bench_polygons(cfg: EnvConfig, count: int) -> None:
    wc = cfg.world
    snaps = poses(cfg, count)
    rows: dict[str, list[tuple[float, float]]] = {"one call": [], "batched": [], "reference": [], "union": []}
    diffs = []
    for world, e in snaps:
        args = (e.pos[0], float(e.heading[0]), float(e.aperture[0]), wc.fov_range, wc.ring_range, world.ray_edges)
        fast, *t_fast = timed(lambda: visibility_polygon(*args, wc.n_rays))
        ref, *t_ref = timed(lambda: reference_polygon(*args, wc.n_rays))
        polys, *t_batch = timed(lambda: visibility_polygons(e, world.ray_edges, wc.n_rays))
        _, *t_union = timed(lambda: visibility_union(polys))
        rows["one call"].append(t_fast)
        rows["reference"].append(t_ref)
        rows["batched"].append((t_batch[0] / e.count, t_batch[1] / e.count))
        rows["union"].append(t_union)
        diffs.append(fast.symmetric_difference(ref).area / ref.area)
    med = {k: (statistics.median(w for w, _ in v) * 1e3, statistics.median(c for _, c in v) * 1e3) for k, v in rows.items()}
    m = snaps[0][1].count
    print(f"visibility polygon, median ms wall | CPU ({len(snaps)} poses, {wc.n_rays} sector rays):")
    ok = "met" if med["one call"][0] <= POLYGON_GOAL_MS else "NOT met"
    print(f"  one call        {med['one call'][0]:.3f} | {med['one call'][1]:.3f}   (goal <= {POLYGON_GOAL_MS} ms wall: {ok})")
    print(f"  batched         {med['batched'][0]:.3f} | {med['batched'][1]:.3f}   per polygon, {m} enemies per call")
    print(
        f"  reference       {med['reference'][0]:.3f} | {med['reference'][1]:.3f}   sector + ring + union, "
        f"{med['reference'][0] / med['one call'][0]:.1f}x the one call"
    )
    print(f"  union of {m}      {med['union'][0]:.3f} | {med['union'][1]:.3f}   (built only on demand)")
    print(f"  area vs reference: mean relative difference {np.mean(diffs) * 100:.2f} %, max {np.max(diffs) * 100:.2f} %")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8, help="episodes per loop (map seeds 0..N-1)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per loop; the best counts")
    parser.add_argument("--obstacles", type=int, default=6)
    parser.add_argument("--enemies", type=int, default=5)
    parser.add_argument("--polygons", type=int, default=400, help="enemy poses for the polygon timing")
    parser.add_argument("--tiers", action=argparse.BooleanOptionalAction, default=True, help="also time every world tier")
    args = parser.parse_args(argv)
    base = EnvConfig()
    cfg = dataclasses.replace(
        base,
        world=dataclasses.replace(
            base.world, n_obstacles=(args.obstacles, args.obstacles), n_enemies=(args.enemies, args.enemies)
        ),
    )
    print(f"{args.obstacles} obstacles, {args.enemies} enemies, {args.episodes} episodes per loop, best of {args.repeats}")
    floor_cpu, floor_wall = best_rate(lambda: world_floor(cfg, args.episodes), args.repeats)
    print("low-level steps/s (CPU time | wall time):")
    print(f"  world floor            {floor_cpu:8.0f} | {floor_wall:8.0f}")
    for name, loop in (("pf-fov", pf_fov), ("hiding tracker", hiding)):
        cpu, wall = best_rate(lambda: loop(cfg, args.episodes), args.repeats)
        print(f"  {name:22s} {cpu:8.0f} | {wall:8.0f}   {cpu / floor_cpu:.2f}x the floor")
    # The features' heading hypotheses (an option, docs/method.md) change only the features, so the same
    # choices give the same episodes: the ratio to the default is their cost.
    drift = dataclasses.replace(cfg, candidates=dataclasses.replace(cfg.candidates, feature_heading_spread=(-1.0, 0.0, 1.0)))
    rates: dict[tuple[str, bool], float] = {}
    for pipeline, env_cfg in (("default", cfg), ("paper", paper_env(cfg)), ("drift-features", drift)):
        for uniform in (False, True):
            counts: list[tuple[int, int]] = []

            def loop() -> int:
                counts.append(env_loop(env_cfg, args.episodes, uniform))
                return counts[-1][0]

            cpu, wall = best_rate(loop, args.repeats)
            steps, decisions = counts[-1]
            label = f"env {pipeline} ({'uniform' if uniform else 'goal'})"
            rates[pipeline, uniform] = cpu
            versus = f", {cpu / rates['default', uniform]:.3f}x the default's" if pipeline == "drift-features" else ""
            print(
                f"  {label:28s} {cpu:8.0f} | {wall:8.0f}   {cpu / floor_cpu:.2f}x the floor, "
                f"{steps / decisions:.1f} steps per decision{versus}"
            )
            if pipeline == "default" and uniform:
                verdict = "met" if cpu >= ACTOR_GOAL else "NOT met"
                print(f"  a training actor's budget, >= {ACTOR_GOAL} steps/s per core in the default pipeline: {verdict}")
    bench_kernels(cfg, args.polygons)
    bench_polygons(cfg, args.polygons)
    if args.tiers:
        bench_tiers(args.episodes, args.repeats)
    return 0


def bench_tiers(episodes: int, repeats: int) -> None:
    """Steps/s per tier, each in its own world, against the default tier's in the same process."""
    loops: dict[str, Callable[[EnvConfig], int]] = {
        "world floor": lambda c: world_floor(c, episodes),
        "pf-fov": lambda c: pf_fov(c, episodes),
        "hiding tracker": lambda c: hiding(c, episodes),
        "env default (uniform)": lambda c: env_loop(c, episodes, True)[0],
    }
    print("per tier, low-level steps/s per core (CPU time), and the ratio to the default tier's:")
    print(f"  {'tier':8s} " + " ".join(f"{name:>24s}" for name in loops))
    base: dict[str, float] = {}
    for tier in TIERS:
        cfg = with_world(EnvConfig(), tier)
        rates = {name: best_rate(lambda: loop(cfg), repeats)[0] for name, loop in loops.items()}
        base = base or rates
        print(f"  {tier:8s} " + " ".join(f"{rates[n]:11.0f} ({rates[n] / base[n]:.2f}x)".rjust(24) for n in loops))


if __name__ == "__main__":
    sys.exit(main())
