"""Training actors: HavenNav episodes with epsilon-greedy DTQN subgoal choice, published to the learner.

One `Actor` is one world stepped decision by decision. It builds transitions with the adder, stamps each
batch with the weights version its oldest decision was taken with (the version is read when acting, so
weights that arrive between a decision and the batch's flush do not relabel it), buffers a bounded amount while the learner is away (dropping and
counting the oldest beyond `max_buffered`), and keeps acting with its last weights whatever happens to the
learner. The same class serves serial mode (a `LocalLink`) and distributed runs (a `ZenohActorLink`).
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
import uuid
from collections import deque

import numpy as np

from actors.adder import SMDPAdder
from actors.policies import act_single_threaded, is_subgoal_policy, make_policy
from actors.variable_client import VariableClient
from common.config import ActorConfig, ConfigError, EnvConfig
from common.link import ActorLink
from actors.policies.haven import HavenPolicy
from actors.rollout import make_env, run_episode
from common.wire import TransitionBatch, encode_episode, encode_transitions

log = logging.getLogger(__name__)


def epsilon_at(cfg: ActorConfig, index: int, decisions: int) -> float:
    """Linear decay from epsilon_start to epsilon_end, or the fixed Ape-X spread with --apex-spread."""
    if cfg.apex_spread and cfg.num >= 2:
        return 0.4 ** (1 + 7 * index / (cfg.num - 1))
    frac = min(decisions / max(cfg.epsilon_decay, 1), 1.0)
    return cfg.epsilon_start + frac * (cfg.epsilon_end - cfg.epsilon_start)


def training_env_config(cfg: ActorConfig) -> EnvConfig:
    world = dataclasses.replace(cfg.env.world, n_obstacles=cfg.train_obstacles, n_enemies=cfg.train_enemies)
    return dataclasses.replace(cfg.env, world=world)


def default_actor_id(index: int, base: str = "") -> str:
    """A stable id: the configured base (or the host name) and the actor's index."""
    base = base or socket.gethostname().split(".")[0] or "actor"
    return f"{base}-{index}"


def episode_summary(
    actor_id: str, episode: int, map_seed: int, episode_seed: int, version: int, epsilon: float, m: dict[str, float],
    policy: str = "haven",
) -> dict:
    """The wire's episode summary (SPEC section 4) from HavenNavEnv's episode metrics."""
    success = bool(m["success"])
    return {
        "actor": actor_id,
        "episode": episode,
        "map_seed": map_seed,
        "episode_seed": episode_seed,
        "policy": policy,
        "policy_version": version,
        "epsilon": epsilon,
        "success": success,
        "collision": bool(m["collision"]),
        "path_length": m["path_length"],
        "time_to_goal": m["time_to_goal"] if success else None,
        "exposure": m["exposure"],
        "min_clearance": m["min_clearance"],
        # Low-level methods (baselines, lstm) have no SMDP decisions, so no return or decision count.
        "return": m.get("return", 0.0),
        "steps": int(m["steps"]),
        "decisions": int(m.get("decisions", 0)),
    }


class Actor:
    def __init__(self, cfg: ActorConfig, index: int, link: ActorLink, actor_id: str | None = None):
        self.cfg = cfg
        self.index = index
        self.link = link
        self.actor_id = actor_id or default_actor_id(index, cfg.actor_id)
        self.incarnation = uuid.uuid4().hex[:12]
        self.rng = np.random.default_rng([cfg.seed, index, 0xAC7])
        self.env = make_env(cfg.policy, training_env_config(cfg))
        self.k = cfg.env.candidates.history
        self.client = VariableClient(link, self.k)
        self.adder = SMDPAdder(cfg.publish_batch, cfg.n_step)
        self.outbox: deque[tuple[int, bytes]] = deque()
        self.buffered = 0
        self.dropped = 0
        self.seq = 0
        self.decisions = 0
        self.episodes = 0
        self.published = 0
        self._obs = None
        self._info = None
        self._acted_versions: deque[int] = deque()
        """The weights version of each decision given to the adder and not yet flushed, oldest first (the
        adder turns every decision into one transition, in order)."""

    # -- acting ---------------------------------------------------------------------------------------
    def _new_episode(self) -> None:
        lo, hi = self.cfg.train_map_seeds
        map_seed = int(self.rng.integers(lo, hi))
        episode_seed = int(self.rng.integers(2**31))
        self._obs, self._info = self.env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
        self._epsilon_sum = 0.0
        self._decisions_in_episode = 0

    def _choose(self, obs, info) -> tuple[int, float]:
        eps = epsilon_at(self.cfg, self.index, self.cfg.epsilon_offset + self.decisions)
        mask = obs["obs_mask"].astype(bool)
        model = self.client.model
        if model is None or self.rng.random() < eps:
            return int(self.rng.choice(np.flatnonzero(mask))), eps
        return HavenPolicy(model=model).select(obs, info), eps

    def step(self) -> None:
        """One high-level decision (and an episode start or end when due)."""
        self.client.poll()
        if self._obs is None:
            self._new_episode()
        obs, info = self._obs, self._info
        action, eps = self._choose(obs, info)
        self._acted_versions.append(max(self.client.version, 0))
        next_obs, ret, terminated, truncated, info = self.env.step(action)
        self.adder.add(obs, action, ret, info["discount"], next_obs, terminated, truncated)
        self.decisions += 1
        self._epsilon_sum += eps
        self._decisions_in_episode += 1
        if self.adder.ready():
            self._flush_adder()
        if terminated or truncated:
            self._publish_episode(info["episode_metrics"])
            self._obs = None
        else:
            self._obs, self._info = next_obs, info
        self._send()

    def _flush_adder(self) -> None:
        batch = self.adder.pop(self.client.model)
        versions = [self._acted_versions.popleft() for _ in range(len(batch["action"]))]
        tb = TransitionBatch(
            actor=self.actor_id,
            incarnation=self.incarnation,
            seq=self.seq,
            policy_version=versions[0],
            **batch,
        )
        self.seq += 1
        self.outbox.append((tb.size, encode_transitions(tb)))
        self.buffered += tb.size
        # Bounded: while the learner is away keep at most max_buffered transitions, the newest.
        while self.buffered > self.cfg.max_buffered and len(self.outbox) > 1:
            n, _ = self.outbox.popleft()
            self.buffered -= n
            self.dropped += n

    def _send(self) -> None:
        if not self.link.learner_alive():
            return
        while self.outbox:
            n, payload = self.outbox.popleft()
            self.buffered -= n
            self.link.put_transitions(self.actor_id, payload)
            self.published += n

    def _publish_episode(self, m: dict[str, float]) -> None:
        world = self.env.world
        epsilon = self._epsilon_sum / max(self._decisions_in_episode, 1)
        summary = episode_summary(
            self.actor_id, self.episodes, world.map_seed, world.episode_seed, max(self.client.version, 0), epsilon, m,
            self.cfg.policy,
        )
        self.episodes += 1
        if self.link.learner_alive():
            self.link.put_episode(self.actor_id, encode_episode(summary))


class Evaluator:
    """Greedy episodes on the validation maps with the newest weights, published like training episodes
    (epsilon 0): the learner's periodic held-out evaluation, off the learner's hot path."""

    def __init__(self, cfg: ActorConfig, link: ActorLink, actor_id: str):
        self.cfg = cfg
        self.link = link
        self.actor_id = actor_id
        self.client = VariableClient(link, cfg.env.candidates.history)
        self.rounds = 0
        self._last_version = -1

    def run_baseline(self) -> list[dict]:
        """pf-fov on the same validation maps once, so the learning curve has its reference line."""
        policy = make_policy("pf-fov", cfg=self.cfg.env.controller)
        sent = []
        for map_seed in range(*self.cfg.eval_maps):
            m = run_episode(policy, False, self.cfg.env, map_seed, 0)
            summary = episode_summary(self.actor_id, 0, map_seed, 0, 0, 0.0, m, "pf-fov")
            self.link.put_episode(self.actor_id, encode_episode(summary))
            sent.append(summary)
        return sent

    def run_round(self) -> list[dict]:
        """One round over eval_maps if new weights arrived since the last round; the summaries sent."""
        self.client.poll()
        if self.client.model is None or self.client.version == self._last_version:
            return []
        self._last_version = version = self.client.version
        policy = make_policy(self.cfg.policy, model=self.client.model)
        subgoal = is_subgoal_policy(self.cfg.policy)
        sent = []
        for map_seed in range(*self.cfg.eval_maps):
            m = run_episode(policy, subgoal, self.cfg.env, map_seed, 0)
            summary = episode_summary(self.actor_id, self.rounds, map_seed, 0, version, 0.0, m, self.cfg.policy)
            self.link.put_episode(self.actor_id, encode_episode(summary))
            sent.append(summary)
        self.rounds += 1
        return sent


def _actor_process(cfg: ActorConfig, index: int, session=None) -> None:
    """One actor process: its own Zenoh session (opened here unless given), acting until SIGINT/SIGTERM."""
    from common.link import ZenohActorLink
    from common.wire import Keys
    from common.zenoh_session import open_session

    act_single_threaded()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    parent = multiprocessing.parent_process()

    def running() -> bool:
        """Until stopped, or orphaned: a launcher that died (even by SIGKILL) takes its actors with it, so a
        restarted launcher never finds a second actor under the same id."""
        if stop.is_set():
            return False
        if parent is not None:  # a child of `--num N`: watch the launching actor process
            return parent.is_alive()
        return not (cfg.parent_pid and os.getppid() != cfg.parent_pid)

    if session is None:
        session = open_session(cfg.zenoh, "actor")
    actor_id = default_actor_id(index, cfg.actor_id) + ("-eval" if cfg.evaluator else "")
    link = ZenohActorLink(session, Keys(cfg.zenoh.namespace), actor_id)
    try:
        if cfg.evaluator:
            evaluator = Evaluator(cfg, link, actor_id)
            link.fetch_latest()
            while running() and not link.learner_alive():
                stop.wait(0.5)
            evaluator.run_baseline()
            next_round = 0.0
            while running():
                if time.monotonic() >= next_round:
                    next_round = time.monotonic() + cfg.eval_minutes * 60
                    if evaluator.run_round():
                        log.info("evaluator %s: round %d done with weights v%d", actor_id, evaluator.rounds, evaluator.client.version)
                stop.wait(1.0)
            return
        actor = Actor(cfg, index, link, actor_id)
        last = time.monotonic()
        while running():
            actor.step()
            if time.monotonic() - last > 30:
                last = time.monotonic()
                log.info(
                    "actor %s: %d decisions, %d episodes, weights v%d, published %d, buffered %d, dropped %d",
                    actor_id, actor.decisions, actor.episodes, actor.client.version, actor.published,
                    actor.buffered, actor.dropped,
                )  # fmt: skip
    finally:
        link.close()
        session.close()


def _child_process(cfg: ActorConfig, index: int) -> None:
    """Actor ``index`` >= 1 of `--num N`: a session that cannot open is one line on stderr and exit 1."""
    from common.zenoh_session import ZenohSessionError

    try:
        _actor_process(cfg, index)
    except ZenohSessionError as exc:
        print(f"error: actor {index}: {exc}", file=sys.stderr)
        sys.exit(1)


def run_actors(cfg: ActorConfig) -> int:
    """`python -m actors --train`: cfg.num actor processes (this process is actor 0). Raises ConfigError for a
    Zenoh config that does not build; a session that does not open (e.g. no router) is one line and exit 1."""
    import multiprocessing as mp

    from common.zenoh_session import ZenohSessionError, open_session, zenoh_config

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        zenoh_config(cfg.zenoh, "actor")
    except ZenohSessionError as exc:
        raise ConfigError(str(exc)) from None
    try:
        session = open_session(cfg.zenoh, "actor")  # before any child starts, so a failure is one line
    except ZenohSessionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    ctx = mp.get_context("spawn")
    children = [ctx.Process(target=_child_process, args=(cfg, i), daemon=True) for i in range(1, cfg.num)]
    for child in children:
        child.start()
    try:
        _actor_process(cfg, 0, session)
    finally:
        for child in children:
            if child.is_alive():
                os.kill(child.pid, signal.SIGTERM)
        for child in children:
            child.join(timeout=5)
    return 0

