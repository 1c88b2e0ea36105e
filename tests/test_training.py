"""The training system end to end: actor and learner over real Zenoh sessions on loopback, serial mode, the
MCAP log and checkpoints of a run, resume."""

from __future__ import annotations

import dataclasses
import json
import socket
import threading
import time

import numpy as np
import pytest

from actors.actor import Actor, Evaluator, epsilon_at
from common.checkpoint import CheckpointError, load_checkpoint
from common.config import (
    ActorConfig,
    ConfigError,
    DemoConfig,
    DQNConfig,
    EnvConfig,
    LearnerConfig,
    ReplayConfig,
    WorldConfig,
    ZenohConfig,
    paper_env,
    parse_cli,
)
from common.link import LocalLink, ZenohActorLink, ZenohLearnerLink
from common.networks import load_dtqn
from common.wire import Keys, decode_episode, decode_transitions
from common.zenoh_session import free_tcp_endpoint, open_session, wait_for_peer
import learner.__main__ as learner_main_module
from learner.__main__ import main as learner_main
from learner.__main__ import run
from learner.learner import Learner
from learner.log import iter_log
from tests.test_log import assert_log_follows_its_schemas

FAST_WORLD = WorldConfig(max_steps=200)


def small_config(run_dir, **overrides) -> LearnerConfig:
    actor = ActorConfig(publish_batch=16, env=EnvConfig(world=FAST_WORLD), eval_maps=(100, 102))
    cfg = LearnerConfig(
        run_dir=str(run_dir),
        replay=ReplayConfig(capacity=5_000, min_size=64, samples_per_insert=4.0),
        publish_every=5,
        progress_seconds=0.5,
        actor=actor,
        demos=DemoConfig(route_episodes=0),  # recording route's 600 episodes is the quick start's, not a test's
    )
    return dataclasses.replace(cfg, **overrides)


def test_actor_and_learner_exchange_transitions_and_weights_over_zenoh(tmp_path):
    endpoint = free_tcp_endpoint()
    zcfg = ZenohConfig(namespace="haven/test-e2e", endpoint=endpoint)
    cfg = small_config(tmp_path, zenoh=zcfg)
    keys = Keys(zcfg.namespace)
    learner_session = open_session(zcfg, "learner")
    actor_session = open_session(zcfg, "actor")
    learner_link = ZenohLearnerLink(learner_session, keys)
    actor_link = ZenohActorLink(actor_session, keys, "e2e-0")
    try:
        assert wait_for_peer(actor_session)
        learner = Learner(cfg, learner_link, tmp_path)
        learner.publish_weights()
        actor = Actor(cfg.actor, 0, actor_link, "e2e-0")
        deadline = time.monotonic() + 90
        versions = []
        while time.monotonic() < deadline and (learner.dqn.updates < 20 or actor.client.version < 3):
            actor.step()
            learner.ingest()
            learner.train()
            versions.append(actor.client.version)
        assert learner.accepted > 0 and sum(learner.dropped.values()) == 0
        assert learner.dqn.updates >= 20
        assert actor.client.version >= 3, "the actor never saw new weights"
        assert versions == sorted(versions), "weights versions went backwards"
        assert "e2e-0" in learner.alive
        stamped = learner.replay.inserted
        assert stamped == learner.accepted
    finally:
        actor_link.close()
        actor_session.close()
        # The learner sees the actor leave once its liveliness token goes away.
        deadline = time.monotonic() + 60  # bounds a hang only
        while time.monotonic() < deadline and "e2e-0" in learner.alive:
            learner.ingest()
            time.sleep(0.05)
        assert "e2e-0" not in learner.alive
        learner_link.close()
        learner_session.close()


def test_actor_buffers_a_bounded_amount_while_no_learner(tmp_path):
    """No learner: keep acting with the last weights, keep at most max_buffered transitions, count drops."""

    class NoLearner(LocalLink):
        def learner_alive(self) -> bool:
            return False

    cfg = dataclasses.replace(small_config(tmp_path).actor, max_buffered=40, publish_batch=8)
    link = NoLearner()
    actor = Actor(cfg, 0, link, "lonely-0")
    for _ in range(120):
        actor.step()
    assert actor.buffered <= 40
    assert actor.dropped > 0
    assert actor.buffered + actor.dropped + len(actor.adder) == actor.decisions
    assert link.take_transitions(100) == []


def test_serial_run_writes_checkpoint_log_metrics_and_resumes(tmp_path):
    cfg = small_config(tmp_path / "run", serial=True, max_updates=30)
    first = run(cfg, threading.Event())
    assert first.dqn.updates == 30
    run_dir = tmp_path / "run"
    for name in ("checkpoint.pt", "metrics.csv", "run-learner.json", "learning_curve.png"):
        assert (run_dir / name).exists(), name
    records = list(iter_log(run_dir))
    kinds = [rec.kind for rec in records]
    assert kinds.count("transitions") > 0 and "episode" in kinds
    assert any(not r.data["success"] for r in records if r.kind == "episode")  # time_to_goal has no value
    assert assert_log_follows_its_schemas(run_dir / "log")["/episodes"] == kinds.count("episode")
    model = load_dtqn(run_dir / "checkpoint.pt")
    assert model.cfg == cfg.model

    with pytest.raises(Exception, match="--resume"):
        run(cfg, threading.Event())
    resumed = run(dataclasses.replace(cfg, resume=True, max_updates=45), threading.Event())
    assert resumed.dqn.updates == 45
    assert resumed.weights_version > first.weights_version
    assert resumed.replay.sample_calls >= first.replay.sample_calls


def test_run_record_names_the_model_the_run_trains(tmp_path):
    """The model's schema follows the env's; the record says which one was trained, not the flag's default."""
    cfg = small_config(tmp_path, serial=True, max_updates=2)
    env = dataclasses.replace(cfg.actor.env, candidates=dataclasses.replace(cfg.actor.env.candidates, features="exposure"))
    cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, env=env))
    assert cfg.model.features != "exposure"
    run(cfg, threading.Event())
    recorded = json.loads((tmp_path / "run-learner.json").read_text())["config"]["model"]
    trained = load_dtqn(tmp_path / "checkpoint.pt").cfg
    assert (recorded["features"], recorded["n_features"]) == (trained.features, trained.n_features) == ("exposure", 21)


def test_route_advice_travels_with_the_weights_and_the_checkpoint(tmp_path):
    """The actors and every later loader score with the advice the learner trained under."""
    cfg = small_config(tmp_path, serial=True, max_updates=3)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, route_advice=8.0))
    learner = run(cfg, threading.Event())
    assert learner.dqn.updates == 3
    trained = load_dtqn(tmp_path / "checkpoint.pt")
    assert trained.cfg.route_advice == 8.0 and trained.cfg.features == "imagined"
    with pytest.raises(ConfigError, match="route-advice prices"):
        run(dataclasses.replace(cfg, run_dir=str(tmp_path / "paper"), actor=dataclasses.replace(cfg.actor, policy="haven-paper")), threading.Event())
    assert learner_main(["--model.route-advice", "8", "--actor.policy", "haven-paper", "--serial", "--run-dir", str(tmp_path / "cli")]) == 2


def test_serial_run_stops_at_its_episode_budget(tmp_path):
    cfg = small_config(tmp_path / "run", serial=True, max_episodes=3)
    learner = run(cfg, threading.Event())
    assert 3 <= learner.episodes <= 4  # checked once per loop pass, and a pass may end one more episode
    assert learner.alive == {"serial-0"} and learner.stats()["learner/actors_alive"] == 1.0  # announced
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["counters"]["episodes"] == learner.episodes


def test_a_busy_listen_port_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    endpoint = free_tcp_endpoint()
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    with socket.create_server((host, int(port))):  # another program holds the port
        code = learner_main(["--run-dir", str(tmp_path / "run"), "--endpoint", endpoint, "--max-minutes", "0.05"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error: cannot open the Zenoh session for role 'learner'") and "Address already in use" in err


def test_spawned_actors_that_keep_dying_stop_the_run_with_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr(learner_main_module, "MAX_RESTARTS", 2)
    # A client with no router to reach fails at open and exits 1: a failure a restart might cure, unlike exit 2.
    cfg = small_config(tmp_path, spawn_actors=1, evaluator=False, zenoh=ZenohConfig(mode="client", endpoint=free_tcp_endpoint()))
    spawned = learner_main_module.SpawnedProcesses(tmp_path, cfg)
    try:
        with pytest.raises(learner_main_module.SpawnError, match="exited with 1 after 2 restarts"):
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                spawned.watch()
                time.sleep(0.1)
        assert spawned.restarts == 2
    finally:
        spawned.stop()


def test_actors_spawned_by_a_resumed_learner_go_on_with_the_epsilon_schedule_and_fresh_seeds(tmp_path):
    # No learner for them to reach: the spawned actors are stopped at once, only their config is looked at.
    cfg = small_config(tmp_path, spawn_actors=2, evaluator=False, zenoh=ZenohConfig(mode="client", endpoint=free_tcp_endpoint()))
    spawned = learner_main_module.SpawnedProcesses(tmp_path, cfg, accepted=30_000)
    spawned.stop()
    written = parse_cli(ActorConfig, ["--config", str(tmp_path / "actors.toml")], "")
    assert written.epsilon_offset == 15_000 and written.seed == cfg.seed + 1 + 30_000

    def first_episode_epsilon(offset: int) -> float:
        link = LocalLink()
        actor_cfg = dataclasses.replace(cfg.actor, epsilon_decay=100, epsilon_offset=offset, policy="haven")
        actor = Actor(actor_cfg, 0, link, "eps-0")
        while not (episodes := link.take_episodes(1)):
            actor.step()
        return decode_episode(episodes[0][1])["epsilon"]

    assert first_episode_epsilon(100) == pytest.approx(cfg.actor.epsilon_end)
    assert first_episode_epsilon(0) > cfg.actor.epsilon_end + 0.1


def test_a_batch_carries_the_weights_version_its_decisions_were_taken_with(tmp_path):
    cfg = small_config(tmp_path)
    link = LocalLink()
    learner = Learner(cfg, link, tmp_path)
    learner.publish_weights()  # v1
    actor = Actor(dataclasses.replace(cfg.actor, publish_batch=4), 0, link, "stamp-0")
    actor.step()  # acts with v1
    learner.publish_weights()  # v2 arrives before the batch is flushed
    while actor.seq == 0:
        actor.step()  # the other three decisions act with v2
    assert actor.client.version == 2
    (sender, payload), *_ = link.take_transitions(1)
    batch = decode_transitions(payload, history=learner.k, n_candidates=learner.C, n_features=learner.cfg.model.n_features)
    assert sender == "stamp-0" and batch.size == 4 and batch.policy_version == 1


def test_corrupt_checkpoint_is_refused_with_a_clear_error(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_dtqn(path)


def test_evaluator_runs_greedy_rounds_only_for_new_weights(tmp_path):
    cfg = small_config(tmp_path)
    link = LocalLink()
    learner = Learner(cfg, link, tmp_path)
    learner.publish_weights()
    evaluator = Evaluator(cfg.actor, link, "eval-0")
    sent = evaluator.run_round()
    assert [s["map_seed"] for s in sent] == [100, 101]
    assert all(s["epsilon"] == 0.0 and s["policy_version"] == 1 for s in sent)
    assert evaluator.run_round() == []  # same weights: no second round
    learner.ingest()
    assert learner.last_eval["eval/policy_version"] == 1.0
    assert learner.episodes == 0  # evaluation episodes do not count as training episodes
    baseline = evaluator.run_baseline()
    assert [s["policy"] for s in baseline] == ["pf-fov", "pf-fov"]
    learner.ingest()
    assert learner.baseline["baseline/success"] == np.mean([s["success"] for s in baseline])
    assert learner.last_eval["eval/policy_version"] == 1.0  # the baseline round does not overwrite eval/*


def test_epsilon_schedules():
    cfg = ActorConfig(epsilon_decay=100)
    assert epsilon_at(cfg, 0, 0) == 1.0
    assert epsilon_at(cfg, 0, 50) == pytest.approx(0.54)
    assert epsilon_at(cfg, 0, 10_000) == pytest.approx(0.08)
    apex = dataclasses.replace(cfg, apex_spread=True, num=4)
    eps = [epsilon_at(apex, i, 0) for i in range(4)]
    assert eps[0] == pytest.approx(0.4) and eps[-1] == pytest.approx(0.4**8)
    assert np.all(np.diff(eps) < 0)


@pytest.mark.slow
@pytest.mark.timeout(900)  # 800 serial updates plus 144 evaluation episodes: past the 300 s hang guard on a loaded 2-core machine
def test_short_training_beats_the_untrained_policy(tmp_path):
    """Serial training of the paper's configuration (`haven-paper`: obstacle candidates, the 16 features,
    the paper's reward, the potential field; the Double-DQN learner with a faster target copy) on easy maps
    with a tight step cap, where only a direct route makes it in time. The learner is the same in every
    pipeline; the paper's is the one where success separates a trained network from an untrained one (the
    default's hiding tracker reaches the goal whatever it is told). After 800 updates its greedy policy succeeds far more often, on 48 held-out
    episodes, than the network it started from and than the uniformly exploring policy it acted with.

    The claim holds by a wide gap, not at a threshold: measured here, training seeds 0, 1 and 2 all reach
    0.81 to 0.83 success against 0.125 (uniform) and, for seed 1, 0.02 (its untrained network), so the
    float-order differences between machines cannot flip it. A learner that does not learn fails it: with
    the update disabled the greedy policy is the untrained network; with the reward's sign flipped it
    reached 0.0. Seed 1 is used because its untrained network is poor; checked below, since a network that
    happened to head for the goal already would hide a learner that does not learn."""
    from actors.policies.haven import HavenPolicy
    from actors.rollout import run_episode

    world = WorldConfig(max_steps=150, n_obstacles=(4, 6), n_enemies=(2, 3))
    env = paper_env(EnvConfig(world=world))
    actor = ActorConfig(
        policy="haven-paper", publish_batch=16, env=env, train_obstacles=(4, 6), train_enemies=(2, 3), epsilon_decay=1500
    )
    cfg = LearnerConfig(
        run_dir=str(tmp_path / "run"),
        serial=True,
        max_updates=800,
        seed=1,
        dqn=DQNConfig(target_period=100),  # the default 500 would copy the target once in this short run
        replay=ReplayConfig(capacity=20_000, min_size=256, samples_per_insert=8.0),
        publish_every=10,
        progress_seconds=30,
        log_transitions=False,
        actor=actor,
    )
    untrained = Learner(cfg, LocalLink(), tmp_path / "untrained").dqn.online  # the same seeded initialization
    learner = run(cfg, threading.Event())

    class Uniform:
        history = 3

        def __init__(self):
            self.rng = np.random.default_rng(0)

        def reset(self):
            pass

        def select(self, obs, info):
            return int(self.rng.choice(np.flatnonzero(obs["obs_mask"])))

    def success(policy) -> float:
        return float(np.mean([run_episode(policy, True, env, m, e)["success"] for m in range(100, 116) for e in range(3)]))

    start = success(HavenPolicy(model=untrained, method="haven-paper"))
    assert start <= 0.3, f"the untrained network already succeeds {start:.2f}: pick another seed"
    learned, uniform = success(HavenPolicy(model=learner.dqn.online, method="haven-paper")), success(Uniform())
    assert learned >= 0.5 and learned >= max(start, uniform) + 0.4, (learned, start, uniform)
