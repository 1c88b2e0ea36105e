"""Run one episode of any method on a (map seed, episode seed) and return its metrics."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from actors.env import HavenNavEnv
from actors.policies.base import run_low_level
from actors.world import World
from common.config import EnvConfig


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
