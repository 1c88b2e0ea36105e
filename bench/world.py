"""Speed of the 2D world on one core: low-level steps per second and the cost of a visibility polygon.

    python bench/world.py [--episodes 8] [--repeats 3] [--obstacles 6] [--enemies 5] [--polygons 400] [--no-tiers]

Loops (each on evaluation-style maps, fixed seeds, resets included; exposure is checked every step):
- world floor: `World.step` with the agent standing still, 150 steps per episode (integrator, pymunk,
  enemies, exposure, metrics: what every method pays);
- pf-fov: the PF + predicted-FoV baseline (the world plus HAVEN's controller every step);
- hiding: the world plus the default's hiding tracker (actors/tracker.py) every step, aimed at the goal;
- env: `HavenNavEnv` in the default pipeline (hiding tracker; the paper's candidates, imagined features and
  history every H = 8 steps) and in the paper's (potential field; visibility polygons, candidates, features and
  history every H = 20 steps), always choosing the goal, and choosing uniformly among the valid candidates
  (what a training actor at epsilon 1 does).
- env drift-features: the default pipeline with the features predicted along the tracker's heading
  hypotheses (`--actor.env.candidates.feature-heading-spread -1 0 1`), with its ratio to the default's;
- env exposure-features: the default pipeline with an earlier default's schema (`--actor.env.candidates.features
  exposure`: without the route's predicted exposure over 15 s), with its ratio to the default's;
- env lookahead-features: the default pipeline with the previous default's schema (`--actor.env.candidates.features
  lookahead`: straight routes on heading hypotheses instead of the imagined ones), with its ratio to the default's;
- env detour-features: the default pipeline with the route priced around the obstacles (`--actor.env.candidates.features
  detour`), with its ratio to the default's.
Per tier (common/world_presets.py, docs/tiers.md): the world floor, pf-fov, the hiding tracker and the env's
default pipeline choosing uniformly, in each tier's own world (its counts, not --obstacles/--enemies), with
the ratio to the default tier's figure. Each figure is the best of --repeats runs, as CPU time of this process (`time.process_time`, robust to other
load on a shared machine) and as wall time. Ratios are against the world floor measured in the same process.

Compiled against numpy: the exposure test against predicted enemies (`seen_by_tracks`,
`HeadingHypotheses.seen_chance`) and `Clearance` are numba kernels; the vectorized numpy they replaced is kept
here as the baseline, run in the same process. Per call on the hiding tracker's own queries (its fan's
rollout points at the tested times, on snapshots of evaluation episodes), with whether both give the same
bits; then the hiding tracker and the default env loops with the numpy versions swapped in, alternating
with the compiled ones, with whether both made the same number of steps (the same episodes).

Visibility polygon: median time of one `visibility_polygon` call over random enemy poses, the per-polygon
time of the batched `visibility_polygons`, and, as the baseline in the same process, the straightforward
construction (ray-cast sector polygon and ring polygon, repaired, then united) with the mean relative area
difference between the two.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import statistics
import sys
import time
from collections.abc import Callable, Iterator

import numpy as np
import shapely
from shapely.geometry import Polygon

import actors.tracker as tracker_module
import common.geometry as geometry
from actors.env import HavenNavEnv
from actors.policies._planning import Clearance
from actors.policies.pf_fov import PotentialFieldPolicy
from actors.tracker import HidingTracker
from actors.world import World
from common.config import EnvConfig, paper_env, with_world
from common.world_presets import TIERS
from common.geometry import (
    EnemyState,
    HeadingHypotheses,
    Obstacles,
    cast_rays,
    segments_blocked,
    visibility_polygon,
    visibility_polygons,
    visibility_union,
)

ACTOR_GOAL = 2_000
"""Low-level steps/s per core a training actor must keep in the default pipeline (30 minutes of data)."""
POLYGON_GOAL_MS = 0.3
CALLS = 10
"""Calls timed together per snapshot in the compiled-against-numpy comparison (one is near the clock's noise)."""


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


def numpy_seen_by_tracks(points, tracks, headings, apertures, enemies: EnemyState, occluders) -> np.ndarray:
    """`common.geometry.seen_by_tracks` as the vectorized numpy it was before it was compiled: the tracks out
    of range of every point dropped, the sector-or-ring test of all (point, track) pairs at once, then the
    pairs in view against every edge."""
    points = np.asarray(points, dtype=float)
    K, T = points.shape[:2]
    M = tracks.shape[1]
    seen = np.zeros((K, T, M), dtype=bool)
    if M == 0 or K * T == 0:
        return seen
    flat = points.reshape(-1, 2)
    centre = flat.sum(axis=0) / len(flat)
    spread = np.sqrt(((flat - centre) ** 2).sum(axis=1).max())
    offset = tracks - centre
    gap = np.sqrt((offset * offset).sum(axis=2)).min(axis=0) - spread
    near = np.flatnonzero(gap <= max(enemies.fov_range, enemies.ring_range))
    if len(near) == 0:
        return seen
    epos, heading = tracks[:, near], headings[:, near]
    aperture = apertures[near] if len(apertures) == M else apertures
    rx = points[:, :, None, 0] - epos[None, :, :, 0]
    ry = points[:, :, None, 1] - epos[None, :, :, 1]
    dist = np.hypot(rx, ry)
    along = rx * np.cos(heading) + ry * np.sin(heading)
    in_sector = (dist <= enemies.fov_range) & (along >= dist * np.cos(aperture / 2))
    ki, ti, mi = np.nonzero(in_sector | (dist <= enemies.ring_range))
    edges = occluders.edges if isinstance(occluders, Obstacles) else occluders  # the env passes its Obstacles
    blocked = segments_blocked(epos[ti, mi], points[ki, ti], edges)
    seen[ki[~blocked], ti[~blocked], near[mi[~blocked]]] = True
    return seen


def numpy_seen_chance(self: HeadingHypotheses, points, enemies: EnemyState, enemy_velocity, occluders) -> np.ndarray:
    """`HeadingHypotheses.seen_chance` on `numpy_seen_by_tracks`, as before it was compiled."""
    M, J, T = enemies.count, self.drift.shape[1], len(self.drift)
    headings = enemies.heading[None, :, None] + self.drift[:, None, :]
    ux, uy = (enemy_velocity * self.dt).T[:, None, :, None]
    wx, wy = self.walk[:, None, :, 0], self.walk[:, None, :, 1]
    tracks = enemies.pos[None, :, None] + np.stack([ux * wx - uy * wy, uy * wx + ux * wy], axis=-1)
    seen = numpy_seen_by_tracks(
        points, tracks.reshape(T, M * J, 2), headings.reshape(T, M * J),
        np.repeat(enemies.aperture, J if len(enemies.aperture) == M else 1), enemies, occluders,
    ).reshape(*points.shape[:2], M, J)  # fmt: skip
    return 1.0 - np.prod(1.0 - seen.sum(axis=3) / J, axis=2)


class NumpyClearance(Clearance):
    """`Clearance` as the vectorized numpy it was before it was compiled."""

    def __init__(self, obstacles, bounds):
        super().__init__(obstacles, bounds)
        self._owner = np.repeat(np.arange(len(self._starts) - 1), np.diff(self._starts))

    def __call__(self, points, centre=None, reach=math.inf):
        points = np.asarray(points, dtype=float)
        pts = points.reshape(-1, 2)
        out = self.walls(pts)
        if len(self._centre):
            near = np.ones(len(self._centre), dtype=bool)
            if centre is not None and math.isfinite(reach):
                near = np.hypot(*(self._centre - np.asarray(centre, dtype=float)).T) - self._radius <= reach
            if near.any():
                out = np.minimum(out, self._obstacle_distance(pts, np.flatnonzero(near[self._owner])))
        return out.reshape(points.shape[:-1])

    def _obstacle_distance(self, pts, edges):
        ax, ay, ex, ey = self._ax[edges], self._ay[edges], self._ex[edges], self._ey[edges]
        rx, ry = pts[:, 0:1] - ax, pts[:, 1:2] - ay
        t = np.clip((rx * ex + ry * ey) / self._ee[edges], 0.0, 1.0)
        dist = np.hypot(rx - t * ex, ry - t * ey).min(axis=1)
        left = ex * ry - ey * rx >= 0
        owner = self._owner[edges]
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        inside = np.logical_and.reduceat(left, starts, axis=1).any(axis=1)
        return np.where(inside, -dist, dist)


@contextlib.contextmanager
def numpy_versions() -> Iterator[None]:
    """The numpy versions in place of the compiled ones, wherever the tracker, the features and the
    planners look them up."""
    saved = geometry.seen_by_tracks, HeadingHypotheses.seen_chance, tracker_module.Clearance
    geometry.seen_by_tracks, HeadingHypotheses.seen_chance, tracker_module.Clearance = (
        numpy_seen_by_tracks, numpy_seen_chance, NumpyClearance
    )  # fmt: skip
    try:
        yield
    finally:
        geometry.seen_by_tracks, HeadingHypotheses.seen_chance, tracker_module.Clearance = saved


def bench_compiled(cfg: EnvConfig, episodes: int, repeats: int, count: int) -> None:
    """The compiled exposure test and clearance against the numpy they replaced, in this process: per call on
    the hiding tracker's own queries (with whether the results are the same bits), then whole loops."""
    tracker = HidingTracker(cfg.hiding)
    times: dict[str, list[float]] = {key: [] for key in ("seen", "seen numpy", "clearance", "clearance numpy")}
    same = True
    for i, (world, enemies) in enumerate(poses(cfg, count)):
        tracker.bind(cfg.world, world.obstacles)
        numpy_clearance = NumpyClearance(world.obstacles, cfg.world.bounds)
        # The fan's rollout points from a standstill at a random point: what one planning step tests.
        start = np.random.default_rng(i).uniform(-4.0, 14.0, 2)
        points = start + tracker.dt * np.cumsum(tracker.fan[:, None, :] * (1 - tracker.lag), axis=1)
        tested, near = points[:, tracker.exposure_index], points[:, : tracker.contact_steps]
        hyp, vel, edges = tracker.hypotheses, world.enemy_velocity, world.obstacle_edges
        results = []
        for key, call in (
            ("seen", lambda: hyp.seen_chance(tested, enemies, vel, edges)),
            ("seen numpy", lambda: numpy_seen_chance(hyp, tested, enemies, vel, edges)),
            ("clearance", lambda: tracker.clearance(near, start, tracker.reach)),
            ("clearance numpy", lambda: numpy_clearance(near, start, tracker.reach)),
        ):
            out, _, cpu = timed(lambda: [call() for _ in range(CALLS)][-1])
            times[key].append(cpu / CALLS)
            results.append(out)
        same &= np.array_equal(results[0], results[1]) and np.array_equal(results[2], results[3])
    med = {k: statistics.median(v) * 1e6 for k, v in times.items()}
    print(f"compiled against numpy, in this process ({count} snapshots, a fan of {len(tracker.fan)}):")
    print("  median us CPU per call, compiled | numpy:")
    for name, key in (("exposure (heading hypotheses)", "seen"), ("clearance", "clearance")):
        ratio = med[key + " numpy"] / med[key]
        print(f"  {name:30s} {med[key]:7.1f} | {med[key + ' numpy']:7.1f}   {ratio:.1f}x")
    print(f"  same results, bit for bit: {'yes' if same else 'NO'}")
    loops: dict[str, Callable[[], int]] = {
        "hiding tracker": lambda: hiding(cfg, episodes),
        "env default (uniform)": lambda: env_loop(cfg, episodes, True)[0],
        "env default (goal)": lambda: env_loop(cfg, episodes, False)[0],
    }
    print("  low-level steps/s (CPU time), compiled | numpy, runs alternating:")
    for name, loop in loops.items():
        rates: dict[bool, float] = {False: 0.0, True: 0.0}
        steps: dict[bool, int] = {}
        for _ in range(repeats):
            for with_numpy in (False, True):
                with numpy_versions() if with_numpy else contextlib.nullcontext():
                    c0 = time.process_time()
                    steps[with_numpy] = loop()
                    rates[with_numpy] = max(rates[with_numpy], steps[with_numpy] / max(time.process_time() - c0, 1e-9))
        agree = "same steps" if steps[False] == steps[True] else "DIFFERENT steps"
        print(f"  {name:30s} {rates[False]:7.0f} | {rates[True]:7.0f}   {rates[False] / rates[True]:.2f}x ({agree})")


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
    print(f"  {'world floor':34s} {floor_cpu:8.0f} | {floor_wall:8.0f}")
    for name, loop in (("pf-fov", pf_fov), ("hiding tracker", hiding)):
        cpu, wall = best_rate(lambda: loop(cfg, args.episodes), args.repeats)
        print(f"  {name:34s} {cpu:8.0f} | {wall:8.0f}   {cpu / floor_cpu:.2f}x the floor")
    # The features' heading hypotheses and the other schemas (options, docs/method.md) change only the
    # features, so the same choices give the same episodes: the ratio to the default is their cost.
    drift = dataclasses.replace(cfg, candidates=dataclasses.replace(cfg.candidates, feature_heading_spread=(-1.0, 0.0, 1.0)))
    exposure = dataclasses.replace(cfg, candidates=dataclasses.replace(cfg.candidates, features="exposure"))
    detour = dataclasses.replace(cfg, candidates=dataclasses.replace(cfg.candidates, features="detour"))
    lookahead = dataclasses.replace(cfg, candidates=dataclasses.replace(cfg.candidates, features="lookahead"))
    pipelines = (
        ("default", cfg), ("paper", paper_env(cfg)), ("drift-features", drift), ("exposure-features", exposure),
        ("detour-features", detour), ("lookahead-features", lookahead),
    )  # fmt: skip
    rates: dict[tuple[str, bool], float] = {}
    for pipeline, env_cfg in pipelines:
        for uniform in (False, True):
            counts: list[tuple[int, int]] = []

            def loop() -> int:
                counts.append(env_loop(env_cfg, args.episodes, uniform))
                return counts[-1][0]

            cpu, wall = best_rate(loop, args.repeats)
            steps, decisions = counts[-1]
            label = f"env {pipeline} ({'uniform' if uniform else 'goal'})"
            rates[pipeline, uniform] = cpu
            versus = f", {cpu / rates['default', uniform]:.3f}x the default's" if pipeline.endswith("-features") else ""
            print(
                f"  {label:34s} {cpu:8.0f} | {wall:8.0f}   {cpu / floor_cpu:.2f}x the floor, "
                f"{steps / decisions:.1f} steps per decision{versus}"
            )
            if pipeline == "default" and uniform:
                verdict = "met" if cpu >= ACTOR_GOAL else "NOT met"
                print(f"  a training actor's budget, >= {ACTOR_GOAL} steps/s per core in the default pipeline: {verdict}")
    bench_compiled(cfg, args.episodes, args.repeats, args.polygons)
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
