"""The hiding tracker's options, measured: the goal selector (the tracker alone) on tuning maps, paired.

    python bench/tracker.py [--maps 1000 1200] [--episodes 5] [--workers 2] [--variants NAME ...]

Each variant is one `TrackerConfig` (actors/tracker.py); every variant runs the same units through the real
evaluation tool (`actors.evaluate.evaluate`, the goal selector, a fresh output directory each), on training
map seeds, never the test maps 0..99. Printed per variant: success, collision, exposure with its 95 %
map-bootstrap interval, CPU ms per low-level step, and the paired difference in exposure to the first
variant on the same units (map-bootstrap interval): exposure per episode is heavy-tailed, so only paired
differences on about a thousand units tell these variants apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

from actors.evaluate import EvalConfig, evaluate
from actors.evaluate.results import load_rows
from actors.evaluate.stats import cluster_bootstrap_interval, paired_difference
from common.config import EnvConfig, TrackerConfig

CONSTANT_VELOCITY = {"heading_spread": (), "w_exposure": 12.0}
"""The tracker before heading hypotheses (what checkpoints recorded before the option run with)."""
VARIANTS: dict[str, dict] = {
    "constant-velocity": CONSTANT_VELOCITY,
    "exposure-x2": {**CONSTANT_VELOCITY, "w_exposure": 24.0},
    "hypotheses": {"w_exposure": 12.0},
    "shipped": {},
    "hypotheses-x3": {"w_exposure": 36.0},
    "hypotheses-5": {"heading_spread": (-1.5, -0.75, 0.0, 0.75, 1.5), "w_exposure": 12.0},
    "horizon-6s": {"exposure_times": (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0), "w_exposure": 12.0},
    # What the compiled exposure test makes affordable: more planning per step.
    "replan-every-step": {"replan_steps": 1},
    "half-speeds": {"half_speed": True},
    "fan-24": {"directions": 24},
}
"""Name -> the TrackerConfig fields it changes from today's default ('shipped')."""


def run(name: str, changes: dict, args: argparse.Namespace, root: Path) -> list[dict]:
    env = dataclasses.replace(EnvConfig(), hiding=dataclasses.replace(TrackerConfig(), **changes))
    cfg = EvalConfig(
        methods=("goal",), maps=tuple(args.maps), episodes=args.episodes, workers=args.workers,
        out=str(root / name), gallery_maps=(), progress=False, env=env,
    )  # fmt: skip
    evaluate(cfg)
    return load_rows(root / name / "episodes-goal.csv", "goal").rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--maps", type=int, nargs=2, default=[1000, 1200], help="map seeds [start, stop)")
    parser.add_argument("--episodes", type=int, default=5, help="episodes per map")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS),
                        help="the first is the baseline of the paired differences")  # fmt: skip
    args = parser.parse_args(argv)
    if args.maps[0] < 1000:
        parser.error("--maps: tune on training seeds (>= 1000), never on the test (0..99) or validation maps")
    units = (args.maps[1] - args.maps[0]) * args.episodes
    print(f"goal selector, maps {args.maps[0]}..{args.maps[1] - 1} x {args.episodes} episodes ({units} units)")
    print(f"{'variant':<18} {'success':>7} {'coll':>6} {'exposure (s)':>21} {'ms/step':>8} {'paired diff to the first':>30}")
    base: list[dict] | None = None
    with tempfile.TemporaryDirectory(prefix="bench-tracker-") as tmp:
        for name in args.variants:
            rows = {(r["map_seed"], r["episode_seed"]): r for r in run(name, VARIANTS[name], args, Path(tmp))}
            keys = sorted(rows)
            maps = np.array([k[0] for k in keys])
            exposure = np.array([float(rows[k]["exposure"]) for k in keys])
            lo, hi = cluster_bootstrap_interval(exposure, maps, 2000, 0)
            success = np.mean([float(rows[k]["success"]) for k in keys])
            collision = np.mean([float(rows[k]["collision"]) for k in keys])
            ms = 1000 * sum(float(rows[k]["cpu_s"]) for k in keys) / sum(float(rows[k]["steps"]) for k in keys)
            paired = ""
            if base is None:
                base = list(rows.values())
            else:
                d = paired_difference(list(rows.values()), base, 2000, 0)
                paired = f"{d.mean:+.2f} [{d.lo:+.2f}, {d.hi:+.2f}]"
            print(f"{name:<18} {success:7.3f} {collision:6.3f} {exposure.mean():7.2f} [{lo:5.2f}, {hi:5.2f}] {ms:8.3f} {paired:>30}")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
