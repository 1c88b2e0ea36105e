"""The learner: validated transitions -> prioritized replay -> Double-DQN updates -> versioned weights.

Each turn of the training loop (`learner.__main__.run`) calls `ingest()`, which drains what the link holds
(never blocking the network threads), then `train()`, which runs updates while the samples-per-insert
limiter allows, and now and then `report()` and `checkpoint()`. The link is any `common.link.LearnerLink`:
the same class serves distributed runs (ZenohLearnerLink) and serial mode (LocalLink). Everything that must
survive a restart is in `checkpoint()`.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.checkpoint import SNAPSHOT_DIR, CheckpointError, load_checkpoint, save_checkpoint
from common.config import ConfigError, LearnerConfig, method_env, to_dict, validate
from common.features import feature_names
from common.link import LearnerLink
from common.model import model_to_dict
from common.networks import build_model
from common.pipeline import pipeline_record
from common.wire import (
    REASONS, WireError, check_id, decode_episode, decode_transitions, encode_stats, encode_weights, item_shapes,
)
from common.demo_file import DemoFileError
from learner.demos import Demonstrations, demonstrations_path, resolve_demos
from learner.dqn import DoubleDQN
from learner.replay import PrioritizedReplay, ReplayFileError, SamplesPerInsertLimiter

log = logging.getLogger("learner")
RECENT_EPISODES = 100
BASELINE_POLICY = "pf-fov"
"""The evaluator's reference method on the validation maps (what the learning curve is compared with)."""


def resolve_model(cfg: LearnerConfig) -> LearnerConfig:
    """The config with the model's feature schema (and width) set from the env its method trains in."""
    schema = method_env(cfg.actor.policy, cfg.actor.env).candidates.features
    model = dataclasses.replace(cfg.model, features=schema, n_features=len(feature_names(schema)))
    try:
        model_to_dict(model)  # the model's own checks, on the schema the method gives it
    except ValueError as exc:
        raise ConfigError(f"--model with --actor.policy {cfg.actor.policy}: {exc}") from None
    return dataclasses.replace(cfg, model=model)


class Learner:
    def __init__(self, cfg: LearnerConfig, link: LearnerLink, run_dir: str | Path, recorder=None, metrics=None):
        cfg = resolve_demos(resolve_model(cfg))
        self.cfg = cfg
        self.link = link
        self.run_dir = Path(run_dir)
        self.recorder = recorder
        self.metrics = metrics
        self.env = method_env(cfg.actor.policy, cfg.actor.env)
        validate(cfg)  # what parse_cli checks, for configs built in code
        torch.manual_seed(cfg.seed)
        self.dqn = DoubleDQN(build_model(cfg.model), cfg.dqn, cfg.demos)
        self.k = cfg.model.history
        self.C = self.env.candidates.max_candidates
        shapes = item_shapes(n_candidates=self.C, history=self.k, n_features=cfg.model.n_features)
        self.fields = {name: (shape, dtype) for name, (dtype, shape) in shapes.items() if name != "priority"}
        self.replay = PrioritizedReplay(cfg.replay, self.fields, seed=cfg.seed)
        self.limiter = SamplesPerInsertLimiter.from_config(cfg.replay)
        self.demos = None
        self.demo_batch = 0
        """Rows of each batch drawn from the demonstrations (the rest, and only they, count as replay samples)."""
        demo_path = demonstrations_path(cfg, self.run_dir)
        if demo_path is not None:
            try:
                self.demos = Demonstrations(demo_path, self.fields, pipeline_record(self.env), cfg.seed)
            except DemoFileError as exc:
                raise ConfigError(f"--demos.{'path' if cfg.demos.path else 'route-episodes'}: {exc}") from None
            self.demo_batch = min(round(cfg.demos.ratio * cfg.dqn.batch_size), cfg.dqn.batch_size - 1)
            log.info("%d demonstrations from %s, %d of every %d batch rows", len(self.demos), demo_path,
                     self.demo_batch, cfg.dqn.batch_size)  # fmt: skip
        self.weights_version = 0
        self.received = 0
        self.accepted = 0
        self.dropped: collections.Counter[str] = collections.Counter({r: 0 for r in REASONS})
        self.episodes = 0
        self.checkpoints_written = 0
        self.recent: collections.deque[dict[str, Any]] = collections.deque(maxlen=RECENT_EPISODES)
        self.incarnations: dict[str, str] = {}
        self.alive: set[str] = set()
        self.lag = collections.deque(maxlen=1000)
        self.eval_rounds: dict[tuple[str, int], list[dict[str, Any]]] = {}
        self.last_eval: dict[str, float] = {}
        self.baseline: dict[str, float] = {}
        self.last_result = None
        self.started = time.monotonic()
        self.elapsed_before = 0.0  # wall time of earlier runs of a resumed training
        self._rate_mark = (time.monotonic(), 0, 0)
        self.rates = {"updates_per_s": 0.0, "transitions_per_s": 0.0}

    # -- weights ---------------------------------------------------------------------------------------
    def publish_weights(self) -> None:
        self.weights_version += 1
        payload = encode_weights(self.weights_version, model_to_dict(self.cfg.model), self.dqn.online.state_dict())
        self.link.put_weights(payload)

    # -- intake -----------------------------------------------------------------------------------------
    def ingest(self, limit: int = 512) -> int:
        """Validate and store what arrived; bad messages are dropped and counted by reason. Returns accepted."""
        for actor, joined in self.link.actor_events():
            if joined and actor not in self.alive:
                log.info("actor %s joined", actor)
                self.alive.add(actor)
            elif not joined and actor in self.alive:
                log.info("actor %s left", actor)
                self.alive.discard(actor)
        accepted = 0
        for sender, payload in self.link.take_transitions(limit):
            self.received += 1
            try:
                actor = check_id(sender, "sender")  # a key that named no actor is no actor id
                batch = decode_transitions(
                    payload, history=self.k, n_candidates=self.C, n_features=self.cfg.model.n_features, expected_actor=actor
                )
            except WireError as exc:
                self.dropped[exc.reason] += 1
                continue
            if self.incarnations.get(batch.actor) not in (None, batch.incarnation):
                log.info("actor %s restarted (incarnation %s)", batch.actor, batch.incarnation)
            self.incarnations[batch.actor] = batch.incarnation
            items = {name: getattr(batch, name) for name in self.fields}
            self.replay.add(items, np.asarray(batch.priority))
            self.limiter.on_insert(batch.size)
            self.accepted += batch.size
            accepted += batch.size
            self.lag.extend([self.weights_version - batch.policy_version] * batch.size)
            if self.recorder is not None:
                self.recorder.write_transitions({**vars(batch)})
        for sender, payload in self.link.take_episodes(limit):
            try:
                actor = check_id(sender, "sender")  # a key that named no actor is no actor id
                summary = decode_episode(payload)
                if summary["actor"] != actor:
                    raise WireError("bad_actor_id", f"episode claims actor {summary['actor']!r}, sent by {actor!r}")
            except WireError as exc:
                self.dropped[exc.reason] += 1
                continue
            self._on_episode(summary)
        return accepted

    def _on_episode(self, summary: dict[str, Any]) -> None:
        if self.recorder is not None:
            self.recorder.write_episode(summary)
        lo, hi = self.cfg.actor.eval_maps
        if summary["epsilon"] == 0.0 and lo <= summary["map_seed"] < hi:
            key = (summary["actor"], summary["policy"], summary["policy_version"])
            self.eval_rounds.setdefault(key, []).append(summary)
            if len(self.eval_rounds[key]) >= hi - lo:
                self._on_eval(self.eval_rounds.pop(key))
            return
        self.episodes += 1
        self.recent.append(summary)

    def _on_eval(self, episodes: list[dict[str, Any]]) -> None:
        """A complete evaluation round: the trained policy's as eval/*, the evaluator's pf-fov reference
        round (same maps, same seeds) as baseline/*."""
        policy = episodes[0]["policy"]
        prefix = "baseline" if policy == BASELINE_POLICY else "eval"
        result = {
            f"{prefix}/success": float(np.mean([e["success"] for e in episodes])),
            f"{prefix}/exposure": float(np.mean([e["exposure"] for e in episodes])),
            f"{prefix}/collision": float(np.mean([e["collision"] for e in episodes])),
            f"{prefix}/path_length": float(np.mean([e["path_length"] for e in episodes])),
        }
        if prefix == "eval":
            result["eval/policy_version"] = float(episodes[0]["policy_version"])
            self.last_eval = result
        else:
            self.baseline = result
        log.info(
            "%s v%d on %d validation maps: success %.2f exposure %.2f s collision %.2f",
            policy, episodes[0]["policy_version"], len(episodes), result[f"{prefix}/success"],
            result[f"{prefix}/exposure"], result[f"{prefix}/collision"],
        )  # fmt: skip
        if self.metrics is not None:
            self.metrics.scalars(result, self.dqn.updates, self.wall_minutes())

    # -- learning ------------------------------------------------------------------------------------------
    def train(self, max_updates: int = 8) -> int:
        """Up to max_updates Double-DQN updates, as far as the limiter allows. Returns updates done.

        With demonstrations each batch is ``demo_batch`` of them beside the replay's sample; the limiter and
        the priorities see only the replay's rows."""
        n_replay = self.cfg.dqn.batch_size - self.demo_batch
        done = 0
        while done < max_updates and len(self.replay) >= self.cfg.replay.min_size and self.limiter.can_sample(n_replay):
            sample = self.replay.sample(n_replay)
            items, weights, demo = sample.items, sample.weights, None
            if self.demo_batch:
                expert = self.demos.sample(self.demo_batch)
                items = {name: np.concatenate([items[name], expert[name]]) for name in items}
                weights = np.concatenate([weights, np.ones(self.demo_batch, np.float32)])
                demo = np.arange(len(weights)) >= n_replay
            result = self.dqn.update(items, weights, demo)
            self.replay.update_priorities(sample.indices, sample.generations, result.td_errors[:n_replay])
            self.limiter.on_sample(n_replay)
            self._after_update(result)
            done += 1
        return done

    def pretrain(self, stop=None) -> int:
        """DQfD's pre-training: updates on demonstrations alone until ``demos.pretrain_updates`` are done
        (a resumed run does only what is left). Returns updates done."""
        todo = self.cfg.demos.pretrain_updates - self.dqn.updates if self.demos is not None else 0
        batch_size = self.cfg.dqn.batch_size
        done = 0
        last = time.monotonic()
        while done < todo and not (stop is not None and stop.is_set()) and not (
            self.cfg.max_minutes and self.wall_minutes() >= self.cfg.max_minutes
        ):
            result = self.dqn.update(self.demos.sample(batch_size), np.ones(batch_size, np.float32), np.ones(batch_size, bool))
            self._after_update(result)
            done += 1
            if time.monotonic() - last >= self.cfg.progress_seconds:
                last = time.monotonic()
                log.info("pre-training on demonstrations: %d of %d updates, margin loss %.3g", done, todo, result.margin_loss)
        return done

    def _after_update(self, result) -> None:
        self.last_result = result
        if self.dqn.updates % self.cfg.publish_every == 0:
            self.publish_weights()
        if self.cfg.snapshot_every and self.dqn.updates % self.cfg.snapshot_every == 0:
            self.snapshot()

    # -- reporting ---------------------------------------------------------------------------------------------
    def wall_minutes(self) -> float:
        return (self.elapsed_before + time.monotonic() - self.started) / 60.0

    def stats(self) -> dict[str, float]:
        now, updates, accepted = time.monotonic(), self.dqn.updates, self.accepted
        t0, u0, a0 = self._rate_mark
        if now - t0 >= 1.0:
            self.rates = {"updates_per_s": (updates - u0) / (now - t0), "transitions_per_s": (accepted - a0) / (now - t0)}
            self._rate_mark = (now, updates, accepted)
        recent = list(self.recent)

        def mean(key: str) -> float:
            return float(np.mean([float(e[key]) for e in recent])) if recent else math.nan

        r = self.last_result
        out = {
            "learner/updates": float(updates),
            "learner/updates_per_s": self.rates["updates_per_s"],
            "learner/transitions_received": float(self.received),
            "learner/transitions_accepted": float(accepted),
            "learner/transitions_per_s": self.rates["transitions_per_s"],
            "learner/dropped": float(sum(self.dropped.values()) + self.link.dropped),
            "learner/replay_size": float(len(self.replay)),
            "learner/samples_per_insert": float(self.limiter.samples_per_insert),
            "learner/weights_version": float(self.weights_version),
            "learner/policy_lag": float(np.mean(self.lag)) if self.lag else 0.0,
            "learner/actors_alive": float(len(self.alive)),
            "losses/loss": r.loss if r else math.nan,
            "losses/mean_q": r.mean_q if r else math.nan,
            "losses/grad_norm": r.grad_norm if r else math.nan,
            "losses/margin": r.margin_loss if r else math.nan,
            "charts/episodes": float(self.episodes),
            "charts/success": mean("success"),
            "charts/exposure": mean("exposure"),
            "charts/collision": mean("collision"),
            "charts/return": mean("return"),
            "charts/epsilon": mean("epsilon"),
            "charts/minutes": self.wall_minutes(),
        }
        out.update({f"dropped/{reason}": float(n) for reason, n in self.dropped.items() if n})
        return out

    def report(self) -> dict[str, float]:
        """Publish stats on NS/stats/learner, log them to the metrics sink, and return them."""
        s = self.stats()
        # Dots, not slashes, on the wire and in the log: Foxglove message paths cannot address '/'.
        flat = {k.replace("/", "."): v for k, v in s.items()}
        self.link.put_stats(encode_stats(flat))
        if self.metrics is not None:
            self.metrics.scalars(s, self.dqn.updates, s["charts/minutes"])
        if self.recorder is not None:
            self.recorder.write_stats(flat)
        return s

    # -- persistence -----------------------------------------------------------------------------------------
    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / "checkpoint.pt"

    def snapshot_path(self, updates: int) -> Path:
        return self.run_dir / SNAPSHOT_DIR / f"update-{updates:07d}.pt"

    def snapshot(self) -> None:
        """Keep the online network as it is now, with the config, counters and pipeline, for a learning curve
        measured afterwards (`python -m actors.curve`): a checkpoint every tool that evaluates reads, without
        what only resuming needs (target network, optimizer, replay)."""
        dqn = self.dqn.state_dict()
        path = self.snapshot_path(self.dqn.updates)
        path.parent.mkdir(exist_ok=True)
        save_checkpoint(path, {
            "dqn": {key: dqn[key] for key in ("model", "online", "updates")},
            "weights_version": self.weights_version,
            "counters": {"episodes": self.episodes, "accepted": self.accepted, "minutes": self.wall_minutes()},
            "config": to_dict(self.cfg),
            "pipeline": pipeline_record(self.env),
        })  # fmt: skip

    def checkpoint(self) -> None:
        """Write checkpoint.pt and, with --save-replay, the replay it names, as one atomic pair.

        The replay goes to a fresh `replay-<n>.npz` first and checkpoint.pt, which names it, replaces the old
        one second: a crash at any point leaves the previous checkpoint and the replay it names intact. Older
        replay files are removed only once the new checkpoint is in place.
        """
        self.checkpoints_written += 1
        state = {
            "dqn": self.dqn.state_dict(),
            "weights_version": self.weights_version,
            "counters": {
                "received": self.received,
                "accepted": self.accepted,
                "episodes": self.episodes,
                "minutes": self.wall_minutes(),
                "limiter_inserts": self.limiter.inserts,
                "limiter_samples": self.limiter.samples,
                "replay_sample_calls": self.replay.sample_calls,
                "checkpoints_written": self.checkpoints_written,
            },
            "replay_file": None,
            "demo_rng": self.demos.rng.bit_generator.state if self.demos is not None else None,
            "config": to_dict(self.cfg),
            "pipeline": pipeline_record(self.env),
        }
        if self.cfg.save_replay:
            state["replay_file"] = f"replay-{self.checkpoints_written:06d}.npz"
            self.replay.save(self.run_dir / state["replay_file"])
        save_checkpoint(self.checkpoint_path, state)
        if self.cfg.save_replay:
            for old in self.run_dir.glob("replay-*.npz"):
                if old.name != state["replay_file"]:
                    old.unlink(missing_ok=True)

    def restore(self) -> None:
        """Load the last checkpoint (and the replay with --save-replay); raises CheckpointError."""
        state = load_checkpoint(self.checkpoint_path)
        try:
            self.dqn.load_state_dict(state["dqn"])
            counters = state["counters"]
            self.weights_version = int(state["weights_version"])
        except (KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{self.checkpoint_path} does not fit this learner: {exc}") from None
        self.received = int(counters["received"])
        self.accepted = int(counters["accepted"])
        self.episodes = int(counters["episodes"])
        self.elapsed_before = float(counters["minutes"]) * 60.0
        self.checkpoints_written = int(counters.get("checkpoints_written", 0))
        replay_name = state.get("replay_file")
        if self.cfg.save_replay and replay_name is None:
            log.warning("the checkpoint was written without --save-replay; starting with an empty buffer")
        elif self.cfg.save_replay:
            if Path(replay_name).name != replay_name:
                raise CheckpointError(f"{self.checkpoint_path} names a replay file outside the run dir: {replay_name!r}")
            try:
                self.replay = PrioritizedReplay.load(self.run_dir / replay_name, self.cfg.replay, self.fields)
                self.limiter.on_insert(int(counters["limiter_inserts"]))
                self.limiter.on_sample(int(counters["limiter_samples"]))
                log.info("restored %d replay transitions from %s", len(self.replay), replay_name)
            except (ReplayFileError, FileNotFoundError) as exc:
                log.warning("replay not restored (%s); starting with an empty buffer", exc)
        if self.demos is not None and state.get("demo_rng") is not None:
            self.demos.rng.bit_generator.state = state["demo_rng"]
        # Beta keeps annealing from where it was, even with a fresh buffer.
        self.replay.sample_calls = int(counters["replay_sample_calls"])
        log.info("resumed at update %d, weights v%d", self.dqn.updates, self.weights_version)
