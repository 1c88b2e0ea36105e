"""Which env each method runs in, and one episode of any method.

- `make_env`: the env a learned method trains in (the training actors build theirs with it).
- `policy_env`: the env config a subgoal policy is evaluated in (its checkpoint's pipeline).
- `run_episode`: one episode of any method on a (map seed, episode seed), and its metrics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

from actors.env import HavenNavEnv
from actors.heading_env import HeadingNavEnv
from actors.policies.base import run_low_level
from actors.world import World
from common.config import EnvConfig, method_env


def make_env(policy: str, config: EnvConfig, map_seeds: Sequence[int] | None = None) -> gym.Env:
    """The env a learned method trains in, by its registry name.

    lstm: HeadingNavEnv. lstm-mpc: HavenNavEnv whose subgoals the MPPI tracker drives. haven-paper: HavenNavEnv
    in the paper configuration (common.config.paper_env). haven, haven-k1 (and any other name): HavenNavEnv
    as `config` says (the default pipeline). The history length k is config.candidates.history.
    """
    config = method_env(policy, config)
    if policy == "lstm":
        return HeadingNavEnv(config, map_seeds)
    if policy == "lstm-mpc":
        from actors.policies.mppi import MPPITracker

        return HavenNavEnv(config, map_seeds, tracker=MPPITracker())
    return HavenNavEnv(config, map_seeds)


def policy_env(policy: Any, env_cfg: EnvConfig) -> EnvConfig:
    """The env a subgoal policy runs in: the pipeline its checkpoint records (`env_config`, on `env_cfg`'s
    world), with histories of its network's length k (e.g. 1 for the memory-less ablation)."""
    if hasattr(policy, "env_config"):
        env_cfg = policy.env_config(env_cfg)
    k = getattr(policy, "history", env_cfg.candidates.history)
    if k != env_cfg.candidates.history:
        env_cfg = dataclasses.replace(env_cfg, candidates=dataclasses.replace(env_cfg.candidates, history=k))
    return env_cfg


def run_episode(
    policy: Any,
    subgoal: bool,
    env_cfg: EnvConfig,
    map_seed: int,
    episode_seed: int,
    render: str | Path | None = None,
    video: str | Path | None = None,
) -> dict[str, float]:
    """One episode of `policy` (a LowLevelPolicy, or a SubgoalPolicy when `subgoal`); optionally a PNG
    (`render`) and an animated GIF (`video`) of it."""
    if video:
        from actors.render import Decision, render_gif
    decisions = []
    if subgoal:
        env = HavenNavEnv(policy_env(policy, env_cfg), tracker=getattr(policy, "tracker", None))
        obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
        if hasattr(policy, "attach"):  # the oracle clones the env's world
            policy.attach(env)
        policy.reset()
        done = False
        while not done:
            t, cands = env.world.t, env.cands
            action = policy.select(obs, info)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            if video:
                decisions.append(Decision(t, cands, 0 if info["invalid_action"] else int(action)))
        world, subgoals, cands, metrics = env.world, env.subgoals, env.cands, info["episode_metrics"]
    else:
        world = World(env_cfg.world, map_seed, episode_seed)
        metrics = run_low_level(world, policy)
        subgoals, cands = None, None
    if render:
        from actors.render import render_png

        render_png(world, render, subgoals, cands)
    if video:
        render_gif(world, video, decisions)
    return metrics
