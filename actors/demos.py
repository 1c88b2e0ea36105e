"""`python -m actors.demos`: record a demonstrator's decisions on training maps, to seed training (DQfD).

Two demonstrators. The fair oracle (SPEC section 8, the default): at each decision it clones the world with
fresh enemy noise and tries every valid candidate, so it knows the present and the dynamics, never the
future; its choices depend on what the network cannot see. Route (actors/policies/route.py): the
hand-written rule over the actor's own feature schema, so its choices are a function of the network's
input, learnable by construction, and about 0.7 CPU s per episode. Its
episodes are drawn like a training actor's (training map seeds, the widened obstacle and enemy counts, the
env the method trains in) from ``seed``, and every decision becomes one transition in the learner's replay
layout (the training actors' adder, n = 1). The file (common/demo_file.py) holds them with a
``meta`` record of the pipeline, the config and the demonstrator's own success and exposure, and
``run-demos.json`` (config, git revision, packages) goes beside it. The learner reads it with
``--demos.path`` (learner/demos.py) and checks it fits the run. The oracle tries every candidate at every
decision: 1,500 episodes of the default world's training ranges took 7 minutes on this machine's 2 workers
(the summary line prints the time). An interrupted run writes nothing; rerun it.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from actors.actor import training_env_config
from actors.adder import SMDPAdder
from actors.evaluate.progress import Progress
from actors.policies.oracle import OraclePolicy
from actors.policies.route import RoutePolicy
from actors.rollout import make_env
from common.config import SUBGOAL_LEARNERS, ActorConfig, ConfigError, method_env, parse_cli, to_dict
from common.features import ROUTE_SCHEMAS, feature_names
from common.demo_file import write_demo_file
from common.files import check_writable_file
from common.pipeline import pipeline_record
from common.runinfo import git_revision, write_run_record
from common.wire import item_shapes

DEMONSTRATORS = ("oracle", "route")


@dataclasses.dataclass
class DemosConfig:
    """`python -m actors.demos`: a demonstrator's decisions on training maps, for `python -m learner --demos.path`."""

    out: str = "runs/demos/oracle.npz"
    """The demonstration file to write (refused if it exists); run-demos.json goes beside it."""
    demonstrator: str = "oracle"
    """'oracle' (the fair oracle: uses the simulator) or 'route' (the rule over the actor's feature schema,
    which must be one route reads: lookahead, detour or imagined)."""
    episodes: int = 400
    """Episodes to record (about 21 decisions each in the default world)."""
    seed: int = 0
    """Seeds the maps and episodes drawn (from actor.train_map_seeds, as a training actor draws them)."""
    workers: int = 2
    """Worker processes (spawned); 1 runs in this process. The file does not depend on it."""
    lookahead: int = 0
    """Oracle: low-level steps each candidate is tried for; 0 = the decision period H."""
    w_time: float = 0.1
    """Weight of the time-to-goal estimate (s) against exposed seconds, in the oracle's or route's cost."""
    continuation: int = 0
    """Oracle: low-level steps each clone then tracks the goal after the lookahead (the rollout oracle,
    docs/evaluation.md); 0 = none."""
    progress: bool = True
    """Show a progress bar (episodes/s, ETA) on stderr."""
    actor: ActorConfig = dataclasses.field(default_factory=ActorConfig)
    """The training actors the demonstrations stand in for: their method (actor.policy), env and training
    ranges. Give the learner's --actor options here too; the learner refuses a file of another pipeline."""


def episode_seeds(cfg: DemosConfig) -> list[tuple[int, int]]:
    """The (map seed, episode seed) of every episode, drawn up front so the file is the same for any --workers."""
    rng = np.random.default_rng([cfg.seed, 0xDE40])
    lo, hi = cfg.actor.train_map_seeds
    return [(int(rng.integers(lo, hi)), int(rng.integers(2**31))) for _ in range(cfg.episodes)]


def record_episode(cfg: DemosConfig, map_seed: int, episode_seed: int) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """One demonstrator episode: its transitions (stacked, replay layout) and its metrics."""
    env = make_env(cfg.actor.policy, training_env_config(cfg.actor))
    obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
    if cfg.demonstrator == "oracle":
        expert = OraclePolicy(lookahead=cfg.lookahead, w_time=cfg.w_time, seed=cfg.seed, continuation=cfg.continuation)
        expert.attach(env)
    else:
        expert = RoutePolicy(w_time=cfg.w_time, features=env.config.candidates.features)
    adder = SMDPAdder(batch_size=1)
    done = False
    while not done:
        action = expert.select(obs, info)
        next_obs, ret, terminated, truncated, info = env.step(action)
        adder.add(obs, action, ret, info["discount"], next_obs, terminated, truncated)
        obs, done = next_obs, terminated or truncated
    items = adder.pop(None)
    del items["priority"]
    return items, info["episode_metrics"]


def _record(task: tuple[DemosConfig, int, int, int]) -> tuple[int, dict[str, np.ndarray], dict[str, float]]:
    cfg, index, map_seed, episode_seed = task
    return (index, *record_episode(cfg, map_seed, episode_seed))


def check(cfg: DemosConfig) -> None:
    """Refuse what cannot make a demonstration file, before any episode runs."""
    if cfg.actor.policy not in SUBGOAL_LEARNERS:
        raise ConfigError(f"--actor.policy {cfg.actor.policy}: demonstrations are for the subgoal methods the "
                          f"learner trains ({', '.join(SUBGOAL_LEARNERS)})")  # fmt: skip
    if cfg.demonstrator not in DEMONSTRATORS:
        raise ConfigError(f"--demonstrator {cfg.demonstrator!r}: choose one of {', '.join(DEMONSTRATORS)}")
    if cfg.demonstrator == "route":
        schema = method_env(cfg.actor.policy, cfg.actor.env).candidates.features
        if schema not in ROUTE_SCHEMAS:
            raise ConfigError(f"--demonstrator route reads a schema of {ROUTE_SCHEMAS}; the actor's is {schema!r}")
        if cfg.lookahead or cfg.continuation:
            raise ConfigError("--lookahead and --continuation set the oracle's rollouts; route has none")
    if cfg.episodes < 1 or cfg.workers < 1 or cfg.lookahead < 0 or cfg.w_time < 0 or cfg.continuation < 0:
        raise ConfigError(
            "need --episodes >= 1, --workers >= 1, --lookahead >= 0, --w-time >= 0 and --continuation >= 0"
        )
    if Path(cfg.out).exists():
        raise ConfigError(f"--out {cfg.out} exists: choose another path or remove it")
    check_writable_file(cfg.out, "--out")


def record(cfg: DemosConfig) -> dict[str, float | int]:
    """Record every episode and write the file; returns what the summary line says."""
    check(cfg)
    started = time.perf_counter()
    tasks = [(cfg, i, m, e) for i, (m, e) in enumerate(episode_seeds(cfg))]
    results: list = [None] * len(tasks)
    progress = Progress(len(tasks), cfg.progress, "demonstrating")
    try:
        if cfg.workers == 1:
            for task in tasks:
                index, items, metrics = _record(task)
                results[index] = (items, metrics)
                progress.advance()
        else:
            with mp.get_context("spawn").Pool(cfg.workers) as pool:
                for index, items, metrics in pool.imap_unordered(_record, tasks):
                    results[index] = (items, metrics)
                    progress.advance()
    finally:
        progress.close()
    env = method_env(cfg.actor.policy, cfg.actor.env)
    shapes = item_shapes(n_candidates=env.candidates.max_candidates, history=env.candidates.history,
                         n_features=len(feature_names(env.candidates.features)))  # fmt: skip
    arrays = {
        name: np.concatenate([items[name] for items, _ in results]).astype(dtype, copy=False)
        for name, (dtype, _) in shapes.items() if name != "priority"
    }  # fmt: skip
    metrics = [m for _, m in results]
    summary = {
        "episodes": len(results),
        "transitions": int(len(arrays["action"])),
        "demonstrator": cfg.demonstrator,
        "demo_success": float(np.mean([m["success"] for m in metrics])),
        "demo_exposure": float(np.mean([m["exposure"] for m in metrics])),
        "minutes": (time.perf_counter() - started) / 60,
    }
    meta = {"pipeline": pipeline_record(env), "config": to_dict(cfg), "git_revision": git_revision(), **summary}
    write_demo_file(cfg.out, arrays, meta)
    write_run_record(Path(cfg.out).parent, to_dict(cfg), "demos")
    return summary


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = parse_cli(DemosConfig, sys.argv[1:] if argv is None else argv, __doc__)
        summary = record(cfg)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: nothing written; rerun the command", file=sys.stderr)
        return 130
    print(f"{cfg.out}: {summary['transitions']} transitions from {summary['episodes']} {cfg.demonstrator} episodes "
          f"({cfg.demonstrator} success {summary['demo_success']:.3f}, exposure {summary['demo_exposure']:.2f} s) "
          f"in {summary['minutes']:.1f} min on {cfg.workers} workers")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
