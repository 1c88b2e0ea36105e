"""The methods and the workers that run them: each method built once and checked before any work, its
fingerprint, the work units (tasks), and a ``spawn`` pool whose workers run every episode on a fresh copy
of the method's policy."""

from __future__ import annotations

import ast
import copy
import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import re
import time
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from actors.evaluate.config import EvalConfig
from actors.policies import LOW_LEVEL, METHODS, SUBGOAL, act_single_threaded, is_subgoal_policy, make_policy
from actors.rollout import policy_env, run_episode
from common.config import ConfigError, EnvConfig, to_dict
from common.pipeline import settings_read

METHOD_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


@dataclasses.dataclass
class MethodSpec:
    """Everything a worker needs to build and run one method; `fingerprint` identifies its results."""

    name: str
    """The row's label: the registry method, or the LABEL of a LABEL=METHOD entry."""
    method: str
    """The registry method."""
    kwargs: dict[str, Any]
    subgoal: bool
    env: EnvConfig
    fingerprint: str
    description: dict[str, Any]


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def parse_method_options(cfg: EvalConfig) -> dict[str, dict[str, Any]]:
    """--checkpoint METHOD=PATH and --option METHOD.KEY=VALUE -> constructor kwargs per method."""
    kwargs: dict[str, dict[str, Any]] = {}
    for item in cfg.checkpoint:
        method, eq, path = item.partition("=")
        if not eq or not method or not path:
            raise ConfigError(f"--checkpoint takes METHOD=PATH, got {item!r}")
        kwargs.setdefault(method, {})["checkpoint"] = path
    for item in cfg.option:
        target, eq, value = item.partition("=")
        method, dot, key = target.partition(".")
        if not eq or not dot or not method or not key.isidentifier():
            raise ConfigError(f"--option takes METHOD.KEY=VALUE, got {item!r}")
        kwargs.setdefault(method, {})[key] = _literal(value)
    return kwargs


def build_methods(cfg: EvalConfig) -> tuple[list[MethodSpec], dict[str, Any], list[str]]:
    """Validate the methods and build each policy once here (a bad name or checkpoint fails before any work).

    Returns the specs, the built policies by name and notes on registered methods skipped by default.
    """
    options = parse_method_options(cfg)
    # LABEL=METHOD evaluates a registry method under another name (two checkpoints of one method, say).
    registry = dict(entry.partition("=")[::2] if "=" in entry else (entry, entry) for entry in cfg.methods)
    names = list(registry)
    explicit = bool(names)
    if not explicit:
        names = [m for m in METHODS if m in LOW_LEVEL or m in options]
        registry = {m: m for m in names}
    for name in names:
        if registry[name] not in LOW_LEVEL and registry[name] not in SUBGOAL:
            raise ConfigError(f"unknown method {registry[name]!r}; known: {', '.join(METHODS)}")
        if not METHOD_NAME.match(name):
            raise ConfigError(f"method name {name!r} cannot name a results file")
    if len(registry) != len(cfg.methods or names):
        raise ConfigError(f"a method is listed twice: {', '.join(names)}")
    for name in options:
        if name not in names:
            raise ConfigError(f"--checkpoint/--option given for {name!r}, which is not evaluated ({', '.join(names)})")
    specs, policies, skipped = [], {}, []
    for name in names:
        kwargs, method = options.get(name, {}), registry[name]
        try:
            policy = make_policy(method, **kwargs)
        except (ImportError, ValueError, TypeError, OSError) as exc:
            if explicit:
                raise ConfigError(f"cannot build method {name!r}: {type(exc).__name__}: {exc}") from None
            skipped.append(f"{name} ({type(exc).__name__}: {exc})")
            continue
        subgoal = is_subgoal_policy(method)
        env = policy_env(policy, cfg.env) if subgoal else cfg.env
        described = {k: (f"{v} (sha256 {_file_sha256(v)})" if k == "checkpoint" else v) for k, v in kwargs.items()}
        # What the results depend on: a low-level method sees only the world of the env config, a subgoal
        # method the settings it reads.
        env_part = settings_read(env, hasattr(policy, "tracker")) if subgoal else {"world": to_dict(env.world)}
        description = {"method": method, "kwargs": described, "env": env_part}
        fingerprint = hashlib.sha256(json.dumps(description, sort_keys=True, default=repr).encode()).hexdigest()
        specs.append(MethodSpec(name, method, kwargs, subgoal, env, fingerprint, description))
        policies[name] = policy
    if not specs:
        raise ConfigError("no method to evaluate" + (f"; skipped: {'; '.join(skipped)}" if skipped else ""))
    return specs, policies, skipped


@dataclasses.dataclass(frozen=True)
class Task:
    method: str
    map_seed: int
    episode_seed: int
    render: str = ""
    """Also write a PNG of the episode here (a gallery task)."""
    video: str = ""
    """... and an animated GIF here (a gallery task with --gallery-video)."""


Outcome = tuple[Task, dict[str, Any] | None, str]
"""A finished task: the metrics row, or None and the error's traceback."""


class Runner:
    """Runs tasks of several methods in one process; each method's policy is built once and copied per
    episode, so an episode's result never depends on what ran before it in the same process."""

    def __init__(self, specs: Sequence[MethodSpec], policies: dict[str, Any] | None = None):
        self.specs = {s.name: s for s in specs}
        policies = policies or {}
        self.policies = {s.name: policies[s.name] if s.name in policies else make_policy(s.method, **s.kwargs) for s in specs}
        act_single_threaded()

    def run(self, task: Task) -> Outcome:
        """(task, metrics row or None, error text); a failing episode is reported, not raised."""
        spec = self.specs[task.method]
        try:
            policy = copy.deepcopy(self.policies[task.method])
            # Pictures are written under a temporary name and renamed: a crash never leaves half a file.
            temporary = {
                final: Path(final).with_name(f".{Path(final).stem}.tmp{Path(final).suffix}")
                for final in (task.render, task.video) if final
            }  # fmt: skip
            start, cpu_start = time.perf_counter(), time.process_time()
            metrics = run_episode(
                policy, spec.subgoal, spec.env, task.map_seed, task.episode_seed,
                temporary.get(task.render), temporary.get(task.video),
            )  # fmt: skip
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
            for final, tmp in temporary.items():
                os.replace(tmp, final)
        except Exception:  # one broken episode must not end the protocol; it is logged and retried on rerun
            return task, None, traceback.format_exc()
        row = {"method": task.method, "map_seed": task.map_seed, "episode_seed": task.episode_seed, **metrics}
        row.update(wall_s=wall, cpu_s=cpu, load1=os.getloadavg()[0])
        return task, row, ""


_WORKER: Runner | None = None
_WORKER_ERROR = ""


def _init_worker(specs: list[MethodSpec]) -> None:
    # A raising Pool initializer makes the pool respawn workers forever; keep the error for the tasks instead.
    global _WORKER, _WORKER_ERROR
    try:
        _WORKER = Runner(specs)
    except Exception:
        _WORKER_ERROR = "worker could not build the policies:\n" + traceback.format_exc()


def _run_in_worker(task: Task) -> Outcome:
    if _WORKER is None:
        return task, None, _WORKER_ERROR
    return _WORKER.run(task)


def run_tasks(specs: list[MethodSpec], policies: dict[str, Any], tasks: list[Task], workers: int) -> Iterator[Outcome]:
    if not tasks:
        return
    if workers <= 1 or len(tasks) == 1:
        runner = Runner(specs, policies)
        for task in tasks:
            yield runner.run(task)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=(specs,)) as pool:
        yield from pool.imap_unordered(_run_in_worker, tasks, chunksize=1)
