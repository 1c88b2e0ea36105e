"""PolyGen time for a 30,000-point cloud on one core: median and p95, with the CDR decode as a baseline.

Run: ``cd /work/main && python bench/polygen.py [--points 30000] [--clouds 20] [--repeats 10]``

Two scenes, each drawn ``--clouds`` times with different seeds: "mixed" (40 % ground, 10 % a canopy above
the band, 50 % on six SPEC-style obstacles, 1 cm noise) and "all in band" (every point on an obstacle wall,
the worst case for the grid and the hulls). The baseline, timed in the same process, is decoding the same
cloud from CDR bytes (``decode_pointcloud2`` + ``pointcloud_xyz``), the other per-frame cost of the bridge.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy loads: one core, as the budget says

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from actors.bridge import ros_msgs  # noqa: E402
from actors.bridge.polygen import polygen, sample_prism_cloud  # noqa: E402

POSE = (4.0, 3.0, 0.7)
BUDGET_MS = 20.0


def random_obstacles(rng: np.random.Generator, count: int = 6) -> list[np.ndarray]:
    """SPEC section 1 obstacles (radius U(0.5, 2), 3 to 5 vertices) within 8 m of the robot."""
    obstacles = []
    for _ in range(count):
        centre = np.array(POSE[:2]) + rng.uniform(-8.0, 8.0, size=2)
        radius = rng.uniform(0.5, 2.0)
        angles = np.sort(rng.uniform(0.0, 2 * math.pi, size=rng.integers(3, 6)))
        obstacles.append(centre + radius * np.column_stack([np.cos(angles), np.sin(angles)]))
    return obstacles


def scene(rng: np.random.Generator, n_points: int, mixed: bool) -> np.ndarray:
    walls = [(o, 0.0, rng.uniform(0.5, 3.0)) for o in random_obstacles(rng)]
    obstacle_cloud = sample_prism_cloud(walls, POSE, n_points // 2 if mixed else n_points, rng, 0.01)
    if not mixed:
        return obstacle_cloud
    x, y = POSE[:2]
    ground = (np.array([[x - 10, y - 10], [x + 10, y - 10], [x + 10, y + 10], [x - 10, y + 10]]), 0.0, 0.0)
    canopy = (np.array([[x + 1, y - 6], [x + 5, y - 6], [x + 5, y - 2], [x + 1, y - 2]]), 2.5, 2.6)
    n_ground = int(0.4 * n_points)
    rest = [
        sample_prism_cloud([ground], POSE, n_ground, rng, 0.01),
        sample_prism_cloud([canopy], POSE, n_points - n_points // 2 - n_ground, rng, 0.01),
    ]
    return np.concatenate([obstacle_cloud, *rest])


def percentiles(seconds: list[float]) -> tuple[float, float]:
    ms = np.array(seconds) * 1e3
    return float(np.median(ms)), float(np.percentile(ms, 95))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=30_000)
    parser.add_argument("--clouds", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})

    print(f"PolyGen, {args.points} points, {args.clouds} clouds x {args.repeats} runs, one core")
    for name, mixed in (("mixed", True), ("all in band", False)):
        rng = np.random.default_rng(0)
        clouds = [scene(rng, args.points, mixed) for _ in range(args.clouds)]
        raws = [ros_msgs.serialize(ros_msgs.make_pointcloud2(c)) for c in clouds]
        polygen(clouds[0], POSE)  # warm-up (imports, first allocations)
        gen_times, decode_times, counts = [], [], []
        for cloud, raw in zip(clouds, raws, strict=True):
            for _ in range(args.repeats):
                start = time.perf_counter()
                ros_msgs.pointcloud_xyz(ros_msgs.decode_pointcloud2(raw))
                middle = time.perf_counter()
                counts.append(len(polygen(cloud, POSE)))
                gen_times.append(time.perf_counter() - middle)
                decode_times.append(middle - start)
        gen_med, gen_p95 = percentiles(gen_times)
        dec_med, dec_p95 = percentiles(decode_times)
        verdict = "within" if gen_p95 <= BUDGET_MS else "OVER"
        print(
            f"  {name:12s} polygen median {gen_med:6.2f} ms  p95 {gen_p95:6.2f} ms  ({verdict} the {BUDGET_MS:.0f} ms "
            f"budget; {np.mean(counts):.1f} polygons)  |  decode median {dec_med:5.2f} ms  p95 {dec_p95:5.2f} ms  |  "
            f"polygen / decode = {gen_med / dec_med:.1f}x"
        )


if __name__ == "__main__":
    main()
