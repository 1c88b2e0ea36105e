"""Demonstrations for the learner (DQfD): a fixed set of expert transitions, sampled uniformly beside the replay.

They come from a file (`--demos.path`), or the learner records route's decisions itself before it trains
(`--demos.route-episodes`: `python -m actors.demos --demonstrator route` as a child process, as the actors
are). The file (common/demo_file.py) is checked whole before training starts: the fields, shapes and dtypes the
learner stores, the pipeline the learner trains in, finite features and rewards, and an expert action that
is a valid candidate. A file that fails any check is refused with what is wrong; it is never partly used.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from common.config import PAPER_METHODS, SUBGOAL_LEARNERS, ConfigError, LearnerConfig, method_env, to_dict
from common.demo_file import DemoFileError, read_demo_file
from common.features import ROUTE_SCHEMAS

log = logging.getLogger("learner")
ROUTE_DEMOS = Path("demos") / "route.npz"
"""Where in the run dir the learner keeps the route demonstrations it records."""

FieldSpec = Mapping[str, tuple[tuple[int, ...], np.dtype]]


def _json_equal(a: Any, b: Any) -> bool:
    return json.loads(json.dumps(a)) == json.loads(json.dumps(b))


class Demonstrations:
    """Expert transitions in the learner's replay layout, and a seeded uniform sampler over them."""

    def __init__(self, path: str | Path, fields: FieldSpec, pipeline: Mapping[str, Any], seed: int) -> None:
        """Load and check ``path`` against the learner's replay ``fields`` and its ``pipeline`` record."""
        self.path = Path(path)
        self.meta, arrays = read_demo_file(self.path)
        if not _json_equal(self.meta.get("pipeline"), pipeline):
            raise DemoFileError(
                f"{self.path} was recorded in another pipeline than the one this run trains in; record it with "
                "the same --actor.policy and --actor.env options (python -m actors.demos)"
            )
        self.items = self._check_items(arrays, fields)
        self.rng = np.random.default_rng([seed, 0xDE405])

    def _check_items(self, arrays: dict[str, np.ndarray], fields: FieldSpec) -> dict[str, np.ndarray]:
        items = {}
        for name, (shape, dtype) in fields.items():
            if name not in arrays:
                raise DemoFileError(f"{self.path}: no {f'item/{name}'!r} array")
            a = arrays[name]
            if a.dtype != np.dtype(dtype) or a.shape[1:] != tuple(shape):
                raise DemoFileError(
                    f"{self.path}: {name} is {a.dtype}{list(a.shape[1:])} per transition, the learner stores "
                    f"{np.dtype(dtype)}{list(shape)}"
                )
            items[name] = a
        sizes = {len(a) for a in items.values()}
        if len(sizes) != 1 or not sizes.pop():
            raise DemoFileError(f"{self.path}: the item arrays are empty or of different lengths")
        for name, a in items.items():
            if a.dtype.kind == "f" and not np.isfinite(a).all():
                raise DemoFileError(f"{self.path}: {name} holds NaN or inf")
        action, mask = items["action"], items["obs_mask"]
        if ((action < 0) | (action >= mask.shape[1])).any() or not mask[np.arange(len(action)), action].all():
            raise DemoFileError(f"{self.path}: an expert action is not a valid candidate of its decision")
        return items

    def __len__(self) -> int:
        return len(self.items["action"])

    def sample(self, n: int) -> dict[str, np.ndarray]:
        """``n`` transitions drawn uniformly with replacement."""
        rows = self.rng.integers(len(self), size=n)
        return {name: a[rows] for name, a in self.items.items()}


def _why_route_cannot_teach(cfg: LearnerConfig) -> str | None:
    """None if route can demonstrate the method this run trains, else why not."""
    schema = method_env(cfg.actor.policy, cfg.actor.env).candidates.features
    if cfg.actor.policy in PAPER_METHODS:
        return f"{cfg.actor.policy} trains as the paper did"
    if cfg.actor.policy not in SUBGOAL_LEARNERS:
        return f"{cfg.actor.policy} commands headings, not subgoals"
    if schema not in ROUTE_SCHEMAS:
        return f"route reads a schema of {ROUTE_SCHEMAS}, {cfg.actor.policy} learns over {schema!r}"
    return None


def resolve_demos(cfg: LearnerConfig) -> LearnerConfig:
    """``cfg`` with the route demonstrations it will really record: none with --demos.path (that file is the
    run's demonstrations) or for a method route cannot teach (logged)."""
    if not cfg.demos.route_episodes:
        return cfg
    if not cfg.demos.path:
        why_not = _why_route_cannot_teach(cfg)
        if why_not is None:
            return cfg
        log.info("no route demonstrations: %s", why_not)
    return dataclasses.replace(cfg, demos=dataclasses.replace(cfg.demos, route_episodes=0))


def demonstrations_path(cfg: LearnerConfig, run_dir: Path) -> Path | None:
    """The file the run's demonstrations are read from (``cfg`` resolved by resolve_demos): --demos.path, the
    route demonstrations the learner records in the run dir, or none."""
    if cfg.demos.path:
        return Path(cfg.demos.path)
    return run_dir / ROUTE_DEMOS if cfg.demos.route_episodes else None


def record_route_demonstrations(cfg: LearnerConfig, run_dir: Path, stop: threading.Event) -> float | None:
    """Record ``cfg.demos.route_episodes`` of route's decisions in the run's pipeline (``cfg`` resolved by
    resolve_demos) unless the run dir holds them already (a resumed run). Returns the seconds spent recording,
    or None if ``stop`` was set first (nothing is written then)."""
    path = run_dir / ROUTE_DEMOS
    seconds = 0.0
    if not path.exists():
        settings = run_dir / "demos.toml"
        settings.write_text(tomli_w.dumps({
            "out": str(path), "demonstrator": "route", "episodes": cfg.demos.route_episodes, "seed": cfg.seed,
            "workers": cfg.demos.workers, "actor": to_dict(cfg.actor),
        }))  # fmt: skip
        log.info("recording %d episodes of route's decisions into %s", cfg.demos.route_episodes, path)
        started = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "actors.demos", "--config", str(settings)])
        while proc.poll() is None:
            if stop.wait(0.5):
                proc.terminate()
                proc.wait()
                return None
        if proc.returncode or not path.exists():
            raise ConfigError(f"--demos.route-episodes: recording route's demonstrations failed (exit {proc.returncode}); its error is above")
        seconds = time.monotonic() - started
    return seconds
