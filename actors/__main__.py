"""`python -m actors`: run a method locally and print its metrics, or run training actors.

`python -m actors --policy pf-fov --episodes 20` runs 20 episodes on evaluation maps and prints the SPEC
section 5 metrics (a learned method also needs --checkpoint). `--train` runs training actors instead: N
processes connect to the learner over Zenoh (`python -m learner --spawn-actors N` starts them itself).
`python -m actors eval --help`: the evaluation protocol (every method on the same seeds, with CIs).
`python -m actors --bridge ros2 --help`: drive a ROS 2 robot or a Unity scene through Zenoh (docs/3d-transfer.md).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from actors.policies import act_single_threaded, is_subgoal_policy, make_policy
from actors.rollout import run_episode
from common.config import LEARNED_METHODS, ActorConfig, ConfigError, parse_cli
from common.files import check_writable_file
from common.interrupt import interrupts

INTERRUPTED_EXIT = 130
"""Exit code after Ctrl-C or SIGTERM (128 + SIGINT, as a shell reports a Ctrl-C)."""


def run_local(cfg: ActorConfig) -> int:
    """Run cfg.episodes episodes of cfg.policy, printing a line per episode and a summary (also of the
    episodes finished before a Ctrl-C or SIGTERM). Returns the exit code."""
    if cfg.render:
        check_writable_file(cfg.render, "--render")
    subgoal = is_subgoal_policy(cfg.policy)
    kwargs = {"checkpoint": cfg.checkpoint} if cfg.policy in LEARNED_METHODS else {}
    try:
        policy = make_policy(cfg.policy, **kwargs)
    except (ValueError, OSError) as exc:  # a missing, corrupt or wrong-kind checkpoint
        raise ConfigError(f"--checkpoint: {exc}" if cfg.checkpoint else str(exc)) from None
    act_single_threaded()
    results = []
    start = time.perf_counter()
    try:
        with interrupts() as interrupted:
            for i in range(cfg.episodes):
                interrupted.check()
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
    except KeyboardInterrupt:
        print(f"interrupted after {len(results)} of {cfg.episodes} episodes", file=sys.stderr)
        if results:
            print(summary_line(cfg.policy, results))
        return INTERRUPTED_EXIT
    print(summary_line(cfg.policy, results))
    for what, path in (("rendered", cfg.render), ("animated", cfg.render_video)):
        if path:
            print(f"{what} the first episode to {path}")
    return 0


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


def split_bridge(argv: list[str]) -> list[str] | None:
    """The arguments for the bridge if ``argv`` holds ``--bridge ros2`` (or ``--bridge=ros2``) anywhere."""
    for i, arg in enumerate(argv):
        if arg == "--bridge" or arg.startswith("--bridge="):
            value = arg.partition("=")[2] if "=" in arg else (argv[i + 1] if i + 1 < len(argv) else "")
            if value != "ros2":
                raise ConfigError(f"--bridge takes 'ros2', got {value!r}")
            return argv[:i] + argv[i + (1 if "=" in arg else 2) :]
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["eval"]:
        from actors.evaluate import main as eval_main

        return eval_main(argv[1:])
    try:
        bridge_argv = split_bridge(argv)
        if bridge_argv is not None:
            from actors.bridge.__main__ import main as bridge_main

            return bridge_main(bridge_argv)
        cfg = parse_cli(ActorConfig, argv, __doc__)
        if cfg.train:
            from actors.actor import run_actors

            return run_actors(cfg)
        return run_local(cfg)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
