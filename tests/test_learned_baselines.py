"""The learned baselines of the paper's section V-C: haven-k1, lstm, lstm-mpc, encomp.

Real torch, real pymunk worlds, real MCAP logs; the serial training runs use the project's one learner.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import msgpack
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from actors.actor import Evaluator
from actors.adder import SMDPAdder
from actors.env import HavenNavEnv
from actors.heading_env import (
    ACTION_DIRECTIONS,
    HEADING_FEATURE_NAMES,
    N_ACTIONS,
    STOP,
    HeadingNavEnv,
    heading_features,
    observe_headings,
)
from actors.policies import is_subgoal_policy, make_policy
from actors.policies.base import run_low_level
from actors.policies.encomp import EnCoMPPolicy
from actors.policies.haven import HavenPolicy
from actors.policies.lstm import LSTMPolicy
from actors.policies.lstm_mpc import LSTMMPCPolicy
from actors.policies.mppi import MPPITracker
from actors.rollout import make_env, run_episode
from actors.variable_client import VariableClient
from actors.world import World
from common.config import (
    ActorConfig,
    DemoConfig,
    DQNConfig,
    EnvConfig,
    LearnerConfig,
    ModelConfig,
    ReplayConfig,
    WorldConfig,
    paper_env,
)
from common.features import NO_ENEMY_DISTANCE, N_FEATURES, feature_names
from common.geometry import EnemyState, Obstacles, box_edges
from common.link import LocalLink
from common.lstm_model import HEADING_DIRECTIONS, EnCoMPNetConfig, EnCoMPQNetwork, LSTMQNetwork, heading_bin
from common.model import DTQN, FEATURE_NAMES, model_from_dict, model_to_dict
from common.networks import build_model, load_encomp, load_q_network
from common.wire import encode_weights
from actors.tracker import HidingTracker
from learner import cql
from learner.__main__ import run
from learner.learner import Learner, resolve_model
from learner.log import McapRecorder

C, F = 9, 16
FAST_WORLD = WorldConfig(max_steps=80)



def lstm_config(**overrides) -> ModelConfig:
    """The end-to-end LSTM's network: the heading env's 16 features (with the paper schema's scales)."""
    return ModelConfig(**{"arch": "lstm", "features": "paper", "n_features": 16, **overrides})


def fresh_lstm(k: int = 3, seed: int = 0, **overrides) -> LSTMQNetwork:
    torch.manual_seed(seed)
    return LSTMQNetwork(lstm_config(history=k, **overrides)).eval()


def random_obs(rng: np.random.Generator, b: int, k: int) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Raw features in realistic ranges, front-padded; returns obs, pad mask and each row's real length."""
    lo = np.array([-5, -5, -1, -1, -20, -20, 0, -5, -5, -20, -20, 0, 0, 0, 0, 0], dtype=np.float32)
    hi = np.array([15, 15, 1, 1, 20, 20, 28, 15, 15, 20, 20, 28, 10, 28, 10, 1], dtype=np.float32)
    obs = rng.uniform(lo, hi, size=(b, C, k, F)).astype(np.float32)
    n_real = rng.integers(1, k + 1, size=b)
    pad = np.arange(k)[None, :] >= (k - n_real)[:, None]
    obs *= pad[:, None, :, None]
    return torch.from_numpy(obs), torch.from_numpy(pad), n_real


# -- the LSTM Q-network ----------------------------------------------------------------------------------


def test_lstm_q_network_shapes_k1_and_bad_input():
    rng = np.random.default_rng(0)
    for k in (1, 3):
        net = fresh_lstm(k)
        obs, pad, _ = random_obs(rng, 5, k)
        q = net(obs, pad)
        assert q.shape == (5, C) and q.dtype == torch.float32 and bool(torch.isfinite(q).all())
    net = fresh_lstm(3)
    obs, pad, _ = random_obs(rng, 2, 3)
    with pytest.raises(ValueError, match="k=1"):
        fresh_lstm(1)(obs, pad)
    with pytest.raises(ValueError, match="pad_mask"):
        net(obs, pad[:, :2])
    back_padded = torch.tensor([[True, True, False], [True, True, True]])
    with pytest.raises(ValueError, match="front padding"):
        net(obs, back_padded)
    with pytest.raises(ValueError, match="arch 'lstm'"):
        LSTMQNetwork(ModelConfig(arch="dtqn"))


def test_lstm_q_depends_only_on_real_steps_and_reads_the_last_one():
    rng = np.random.default_rng(1)
    net = fresh_lstm(3)
    obs, pad, n_real = random_obs(rng, 16, 3)
    q = net(obs, pad)
    # Garbage in the padded positions changes nothing.
    noisy = obs + torch.from_numpy(rng.normal(0, 50, obs.shape).astype(np.float32)) * ~pad[:, None, :, None]
    torch.testing.assert_close(net(noisy, pad), q, rtol=0, atol=0)
    # A real history step does change Q.
    row = int(np.flatnonzero(n_real >= 2)[0])
    edited = obs.clone()
    edited[row, :, -2, 0] += 3.0
    assert not torch.allclose(net(edited, pad)[row], q[row])
    # The weights do not depend on k: a front-padded sequence is read exactly as the same net of its length.
    for length in (1, 2):
        short = LSTMQNetwork(lstm_config(history=length)).eval()
        short.load_state_dict(net.state_dict())
        rows = np.flatnonzero(n_real == length)
        if len(rows):
            sub = obs[rows][:, :, 3 - length :]
            torch.testing.assert_close(short(sub, pad[rows][:, 3 - length :]), q[rows], rtol=1e-5, atol=1e-5)


def test_lstm_shared_prefix_batches_compute_the_same_q_as_one_observation_at_a_time():
    """History mode "chosen": the k-1 history steps are shared by all candidates, which big batches exploit."""
    rng = np.random.default_rng(3)
    net = fresh_lstm(3, seed=1)
    obs, pad, n_real = random_obs(rng, 12, 3)
    obs[:, :, :-1] = obs[:, :1, :-1]  # padded positions stay zero
    assert set(n_real.tolist()) == {1, 2, 3}
    batched = net(obs, pad)  # 108 sequences: the shared-prefix path
    one_by_one = torch.cat([net(obs[i : i + 1], pad[i : i + 1]) for i in range(12)])  # 9 each: the general path
    torch.testing.assert_close(batched, one_by_one, rtol=1e-5, atol=1e-5)
    noisy = obs.clone()
    noisy[:, :, :-1] += torch.from_numpy(rng.normal(0, 50, (12, 1, 2, F)).astype(np.float32)) * ~pad[:, None, :-1, None]
    torch.testing.assert_close(net(noisy, pad), batched, rtol=0, atol=0)


def test_model_descriptions_build_either_arch_through_the_wire():
    for cfg in (lstm_config(), lstm_config(history=1, n_layers=1), ModelConfig()):
        desc = msgpack.unpackb(msgpack.packb(model_to_dict(cfg)))
        assert model_from_dict(desc, expect=cfg) == cfg
        net = build_model(model_from_dict(desc))
        assert isinstance(net, LSTMQNetwork if cfg.arch == "lstm" else DTQN)
    assert model_to_dict(lstm_config())["arch"] != model_to_dict(ModelConfig())["arch"]
    with pytest.raises(ValueError, match="arch"):
        model_from_dict(model_to_dict(lstm_config()), expect=ModelConfig())
    with pytest.raises(ValueError, match="arch 'dtqn'"):
        DTQN(lstm_config())
    with pytest.raises(ValueError, match="unknown"):
        build_model(dataclasses.replace(ModelConfig(), arch="gru"))


def test_variable_client_builds_the_lstm_from_a_weights_message():
    net = fresh_lstm(3, seed=4)
    link = LocalLink()
    link.put_weights(encode_weights(7, model_to_dict(net.cfg), net.state_dict()))
    client = VariableClient(link, 3)
    assert client.poll() and client.version == 7
    assert isinstance(client.model, LSTMQNetwork)
    obs, pad, _ = random_obs(np.random.default_rng(2), 3, 3)
    torch.testing.assert_close(client.model(obs, pad), net(obs, pad))


def test_learner_refuses_a_method_with_the_other_network(tmp_path):
    with pytest.raises(ValueError, match="model.arch"):
        Learner(LearnerConfig(actor=ActorConfig(policy="lstm")), LocalLink(), tmp_path)
    with pytest.raises(ValueError, match="model.arch"):
        Learner(LearnerConfig(model=lstm_config(), actor=ActorConfig(policy="haven")), LocalLink(), tmp_path)


# -- the heading env ---------------------------------------------------------------------------------------


def test_heading_env_passes_the_gymnasium_checker():
    env = HeadingNavEnv(EnvConfig(world=FAST_WORLD))
    check_env(env, skip_render_check=True)
    assert env.observation_space["obs"].shape == (N_ACTIONS, 3, N_FEATURES)


def test_heading_features_on_a_hand_built_scene():
    """Agent at the origin, a 2 x 2 m box 2 m east of it, one enemy 6 m north looking south at it."""
    bounds = (-5.0, -5.0, 15.0, 15.0)
    box = np.array([[2.0, -1.0], [4.0, -1.0], [4.0, 1.0], [2.0, 1.0]])
    obstacles = Obstacles([box])
    edges = np.concatenate([obstacles.edges, box_edges(bounds)])
    enemy = EnemyState(np.array([[0.0, 6.0]]), np.array([-np.pi / 2]), np.array([np.deg2rad(60.0)]), 5.0, 1.5)
    goal = np.array([14.0, 14.0])
    f = heading_features(np.zeros(2), np.array([0.5, 0.0]), goal, obstacles, edges, bounds, enemy, False, 0.3)
    assert f.shape == (N_ACTIONS, N_FEATURES) and f.dtype == np.float32
    col = {name: f[:, i] for i, name in enumerate(HEADING_FEATURE_NAMES)}
    east, ne, north, west, stop = 0, 1, 2, 4, STOP
    # Agent and goal: HAVEN's first seven features, the same for every action.
    np.testing.assert_allclose(f[:, :7], np.tile([0, 0, 0.5, 0, 14, 14, math.hypot(14, 14)], (N_ACTIONS, 1)), rtol=1e-6)
    assert HEADING_FEATURE_NAMES[:7] == FEATURE_NAMES[:7]
    np.testing.assert_allclose(col["clear_nearest"], 2.0 - 0.3, rtol=1e-6)  # the box is nearer than any wall
    np.testing.assert_allclose(col["enemy_facing"], 1.0, rtol=1e-6)  # looking straight at the agent
    # Free distance along each heading from the disc's surface: the box east, the west wall, else the cap.
    free = col["clear_heading"][[east, ne, north, west, stop]]
    np.testing.assert_allclose(free, [1.7, 5.0, 5.0, 4.7, 5.0], rtol=1e-5)
    # Look-ahead displacement: 2 m along the heading, shortened by the box east; zero for stop.
    np.testing.assert_allclose(f[east, 9:11], [1.7, 0.0], atol=1e-6)
    np.testing.assert_allclose(f[north, 9:11], [0.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(f[ne, 9:11], 2.0 * HEADING_DIRECTIONS[1], atol=1e-6)
    np.testing.assert_allclose(f[stop, 9:11], 0.0)
    assert (col["n_enemy"] == 1).all() and (col["seen"] == 0).all()
    np.testing.assert_allclose(col["d_min_enemy"][[north, stop]], [4.0, 6.0], rtol=1e-6)
    # The points 2 m north, north-east and north-west are inside the enemy's 5 m, 60 deg sector (4 to 4.8 m
    # away, within 17 deg of its heading); the others are beyond its range.
    assert col["n_vis"].tolist() == [0, 1, 1, 1, 0, 0, 0, 0, 0]
    # Without enemies: no facing, the SPEC's "no enemy" distance, nothing sees anything.
    nobody = EnemyState(np.zeros((0, 2)), np.zeros(0), np.zeros(0), 5.0, 1.5)
    g = heading_features(np.zeros(2), np.zeros(2), goal, obstacles, edges, bounds, nobody, False, 0.3)
    assert (g[:, 8] == 0).all() and (g[:, 13] == NO_ENEMY_DISTANCE).all() and (g[:, 14] == 0).all()


def test_heading_env_step_rewards_goal_progress_and_discounts_the_held_steps():
    env = HeadingNavEnv(EnvConfig(world=FAST_WORLD))
    obs, info = env.reset(options={"map_seed": 3, "episode_seed": 1})
    assert "prev_action" not in info and obs["obs_mask"].all() and obs["pad_mask"].tolist() == [0, 0, 1]
    rc = env.config.reward
    before = math.dist(env.world.position, env.world.goal)
    first = env.observer.features.copy()
    obs, ret, terminated, truncated, info = env.step(1)  # north-east, toward the goal
    after = math.dist(env.world.position, env.world.goal)
    assert info["tau"] == 4 and info["discount"] == pytest.approx(rc.gamma**4)
    assert info["rewards"]["progress"] == pytest.approx(rc.w_progress * (before - after))
    assert info["rewards"]["goal_progress"] == pytest.approx(rc.w_goal_progress * (before - after))
    assert info["rewards"]["progress"] > 0 and info["rewards"]["subgoal"] == 0
    assert info["rewards"]["time"] == pytest.approx(-4 * rc.w_time)
    # The SMDP return discounts the four per-step rewards, so it differs from their plain sum by at most
    # (1 - gamma^3) times the largest magnitudes.
    bound = (1 - rc.gamma**3) * sum(abs(v) for v in info["rewards"].values())
    assert ret != sum(info["rewards"].values()) and abs(ret - sum(info["rewards"].values())) <= bound
    # The history holds the chosen action's features; the last position is now.
    np.testing.assert_array_equal(obs["obs"][:, 1], np.tile(first[1], (N_ACTIONS, 1)))
    np.testing.assert_array_equal(obs["obs"][:, -1], observe_headings(env.world))
    assert obs["pad_mask"].tolist() == [0, 1, 1]
    # Moving north-east from rest at the speed the smoothing allows.
    np.testing.assert_allclose(env.world.velocity / np.linalg.norm(env.world.velocity), ACTION_DIRECTIONS[1], atol=1e-6)
    _, _, _, _, info = env.step("not an action")
    assert info["invalid_action"]


def test_make_env_builds_the_env_each_method_trains_in():
    cfg = EnvConfig(world=FAST_WORLD)
    assert isinstance(make_env("lstm", cfg), HeadingNavEnv)
    mpc = make_env("lstm-mpc", cfg)
    assert isinstance(mpc, HavenNavEnv) and isinstance(mpc.tracker, MPPITracker)
    for name in ("haven", "haven-k1"):
        env = make_env(name, cfg)
        assert isinstance(env, HavenNavEnv) and isinstance(env.tracker, HidingTracker)
    paper = make_env("haven-paper", cfg)
    assert paper.tracker is None and paper.config.candidates.generator == "paper", "the potential field drives"


# -- the policies ----------------------------------------------------------------------------------------------


def test_lstm_policy_replays_the_training_env_greedy_episode_exactly():
    model = fresh_lstm(3, seed=5)
    env = HeadingNavEnv(EnvConfig(world=FAST_WORLD))
    obs, info = env.reset(options={"map_seed": 11, "episode_seed": 2})
    done, actions = False, []
    while not done:  # greedy acting exactly as a training actor does at epsilon 0
        actions.append(HavenPolicy(model=model).select(obs, info))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        done = terminated or truncated
    assert len(set(actions)) >= 2, "a policy that never changes its action would make this test weak"
    policy = LSTMPolicy(model=model)
    world = World(FAST_WORLD, 11, 2)
    metrics = run_low_level(world, policy)
    np.testing.assert_array_equal(np.asarray(world.trajectory), np.asarray(env.world.trajectory))
    assert metrics == env.world.metrics() and metrics["path_length"] > 1.0
    with pytest.raises(ValueError, match="LSTM"):
        LSTMPolicy(model=DTQN())


def test_lstm_mpc_policy_tracks_its_subgoals_with_mppi():
    schema = EnvConfig().candidates.features  # the default pipeline's
    policy = LSTMMPCPolicy(model=fresh_lstm(3, seed=6, features=schema, n_features=len(feature_names(schema))), n_samples=16)
    metrics = run_episode(policy, True, EnvConfig(world=WorldConfig(max_steps=40)), 4, 0)
    assert metrics["steps"] > 0 and metrics["decisions"] >= 1
    assert policy.tracker._world is not None, "the MPPI tracker never drove"
    with pytest.raises(ValueError, match="LSTM"):
        LSTMMPCPolicy(model=DTQN())


def test_haven_k1_runs_in_an_env_built_with_its_k():
    torch.manual_seed(0)
    policy = make_policy("haven-k1", model=DTQN(ModelConfig(history=1)))
    assert is_subgoal_policy("haven-k1")
    metrics = run_episode(policy, True, EnvConfig(world=WorldConfig(max_steps=40)), 5, 0)  # the env default is k = 3
    assert metrics["decisions"] >= 1


def test_the_registry_names_every_learned_baseline():
    names = ("haven-k1", "lstm-mpc", "lstm", "encomp")
    assert [is_subgoal_policy(name) for name in names] == [True, True, False, False]
    for name in names:
        with pytest.raises(ValueError, match="checkpoint"):
            make_policy(name)
    assert isinstance(make_policy("lstm", model=fresh_lstm()), LSTMPolicy)
    assert isinstance(make_policy("lstm-mpc", model=fresh_lstm()), LSTMMPCPolicy)


def _serial_config(run_dir, policy: str, model: ModelConfig, max_steps: int) -> LearnerConfig:
    env = EnvConfig(world=WorldConfig(max_steps=max_steps))
    actor = ActorConfig(policy=policy, publish_batch=8, env=env, eval_maps=(100, 101))
    return LearnerConfig(
        run_dir=str(run_dir), serial=True, max_updates=6, progress_seconds=60.0, publish_every=3, model=model,
        dqn=DQNConfig(batch_size=16), replay=ReplayConfig(capacity=2_000, min_size=16, samples_per_insert=4.0),
        actor=actor, demos=DemoConfig(route_episodes=0),
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize(("policy", "max_steps"), [("lstm", 60), ("lstm-mpc", 40), ("haven-k1", 60)])
def test_each_online_method_trains_briefly_and_its_checkpoint_runs_an_episode(tmp_path, policy, max_steps):
    model = ModelConfig(history=1) if policy == "haven-k1" else lstm_config()
    env = EnvConfig(world=WorldConfig(max_steps=max_steps))
    if policy == "haven-k1":
        env = dataclasses.replace(env, candidates=dataclasses.replace(env.candidates, history=1))
    cfg = _serial_config(tmp_path / "run", policy, model, max_steps)
    cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, env=env))
    learner = run(cfg, threading.Event())
    assert learner.dqn.updates == 6 and learner.accepted >= 16
    net = load_q_network(tmp_path / "run" / "checkpoint.pt")
    assert isinstance(net, DTQN if policy == "haven-k1" else LSTMQNetwork) and net.cfg == resolve_model(cfg).model
    trained = make_policy(policy, checkpoint=str(tmp_path / "run" / "checkpoint.pt"))
    metrics = run_episode(trained, is_subgoal_policy(policy), EnvConfig(world=WorldConfig(max_steps=max_steps)), 7, 0)
    assert metrics["steps"] > 0
    # The training evaluator runs its greedy rounds with this method too, and the learner takes them.
    link = LocalLink()
    watcher = Learner(cfg, link, tmp_path / "watcher")
    watcher.publish_weights()
    (sent,) = Evaluator(cfg.actor, link, "eval-0").run_round()
    assert sent["policy"] == policy and sent["steps"] > 0
    watcher.ingest()
    assert watcher.last_eval["eval/policy_version"] == 1.0 and sum(watcher.dropped.values()) == 0


# -- EnCoMP: offline CQL -------------------------------------------------------------------------------------


def test_heading_bins_follow_the_heading_env_directions():
    np.testing.assert_allclose(ACTION_DIRECTIONS[:8], HEADING_DIRECTIONS)
    assert heading_bin(HEADING_DIRECTIONS * 3.0).tolist() == list(range(8))
    directions = np.array([[1.0, 0.3], [-1.0, -0.01], [0.0, -2.0], [1.0, -0.38], [1.0, -0.45]])
    assert heading_bin(directions).tolist() == [0, 4, 6, 0, 7]


def test_logged_transitions_map_to_candidate_states_and_heading_bins():
    rng = np.random.default_rng(0)
    b, k = 5, 2
    obs = rng.uniform(-5, 15, (b, C, k, F)).astype(np.float32)
    next_obs = rng.uniform(-5, 15, (b, C, k, F)).astype(np.float32)
    action = np.array([0, 3, 8, 1, 2])
    disp = np.array([[1.0, 0.0], [0.0, -2.0], [-1.0, 1.0], [0.0, 0.0], [1.0, 1.0]], dtype=np.float32)
    obs[np.arange(b), action, -1, 9:11] = disp  # cx - x, cy - y of each chosen candidate
    obs[4, 5, 0, 3] = np.nan  # non-finite, but only in a history position, which the state does not read
    next_obs[2, 0, -1, 0] = np.inf  # non-finite in the next state: dropped
    batch = {
        "obs": obs, "obs_mask": np.ones((b, C), np.uint8), "pad_mask": np.ones((b, k), np.uint8), "action": action,
        "reward": np.arange(b, dtype=np.float32), "discount": np.full(b, 0.9, np.float32), "next_obs": next_obs,
        "next_obs_mask": np.ones((b, C), np.uint8), "next_pad_mask": np.ones((b, k), np.uint8),
        "terminal": np.array([0, 0, 0, 0, 1], np.uint8),
    }  # fmt: skip
    rows, dropped = cql.heading_transitions(batch)
    assert dropped == 2  # row 2 (inf next state), row 3 (subgoal on the agent: no direction)
    assert rows["action"].tolist() == [0, 6, 1]
    np.testing.assert_array_equal(rows["state"], obs[[0, 1, 4], :, -1])
    np.testing.assert_array_equal(rows["next_state"], next_obs[[0, 1, 4], :, -1])
    assert rows["reward"].tolist() == [0, 1, 4] and rows["terminal"].tolist() == [0, 0, 1]
    with pytest.raises(ValueError, match="lacks"):
        cql.heading_transitions({k_: v for k_, v in batch.items() if k_ != "reward"})


def test_cql_loss_is_td_plus_the_conservative_gap():
    q_all = torch.tensor([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    action = torch.tensor([0, 2])
    target = torch.tensor([1.0, 2.0])
    total, td, conservative = cql.cql_loss(q_all, action, target, alpha=0.5)
    assert float(td) == pytest.approx(0.5 * (0.0 + 4.0) / 2)
    expected_gap = (math.log(math.exp(1) + math.exp(2) + math.exp(3)) - 1.0 + math.log(3.0)) / 2
    assert float(conservative) == pytest.approx(expected_gap, rel=1e-6)
    assert float(total) == pytest.approx(float(td) + 0.5 * expected_gap, rel=1e-6)


def _synthetic_dataset(n: int, seed: int) -> cql.HeadingDataset:
    """Every logged action is bin 2, every transition terminal with reward 0: Q(s, 2) should be 0."""
    rng = np.random.default_rng(seed)
    obs, _, _ = random_obs(rng, n, 1)
    state = obs[:, :, 0].numpy()
    arrays = {
        "state": state, "mask": np.ones((n, C), np.uint8), "action": np.full(n, 2, np.int64),
        "reward": np.zeros(n, np.float32), "discount": np.full(n, 0.99, np.float32), "next_state": state.copy(),
        "next_mask": np.ones((n, C), np.uint8), "terminal": np.ones(n, np.uint8),
    }  # fmt: skip
    return cql.HeadingDataset(arrays, n, 0)


def test_conservative_term_pushes_unseen_headings_below_the_logged_one(tmp_path):
    data = _synthetic_dataset(256, seed=3)
    gaps = {}
    for alpha in (0.0, 1.0):
        cfg = cql.CQLConfig(out=str(tmp_path / f"a{alpha}" / "c.pt"), updates=300, batch_size=64, lr=1e-3, alpha=alpha,
                            hidden=64, progress_every=0)  # fmt: skip
        trainer, history = cql.train(cfg, data)
        with torch.no_grad():
            q = trainer.online(torch.from_numpy(data.arrays["state"]), torch.from_numpy(data.arrays["mask"]))
        others = torch.cat([q[:, :2], q[:, 3:]], dim=1)
        gaps[alpha] = float((q[:, 2:3] - others).mean())
        first, last = np.mean([h["loss"] for h in history[:20]]), np.mean([h["loss"] for h in history[-20:]])
        assert last < first, f"alpha {alpha}: loss did not decrease ({first} -> {last})"
        assert abs(float(q[:, 2].mean())) < 0.5  # the TD term holds the logged action near its return, 0
    assert gaps[1.0] > 1.0 and gaps[1.0] > gaps[0.0] + 1.0, gaps


def _log_real_transitions(log_dir, episodes: int = 3) -> int:
    """HavenNav transitions from random valid subgoals, batched by the adder, recorded like a learner does (in
    the paper configuration, whose 16-D candidate state EnCoMP learns from)."""
    env = HavenNavEnv(paper_env(EnvConfig(world=WorldConfig(max_steps=100))))
    adder = SMDPAdder(16)
    rng = np.random.default_rng(0)
    written = 0
    with McapRecorder(log_dir) as recorder:
        for episode in range(episodes):
            obs, _ = env.reset(options={"map_seed": 1000 + episode, "episode_seed": episode})
            done = False
            while not done:
                action = int(rng.choice(np.flatnonzero(obs["obs_mask"])))
                next_obs, ret, terminated, truncated, info = env.step(action)
                adder.add(obs, action, ret, info["discount"], next_obs, terminated, truncated)
                obs, done = next_obs, terminated or truncated
                if adder.ready() or (done and episode == episodes - 1 and len(adder)):
                    batch = adder.pop(None)
                    meta = {"actor": "t-0", "incarnation": "abc", "seq": written, "policy_version": 0}
                    recorder.write_transitions({**batch, **meta})
                    written += len(batch["action"])
    return written


def test_encomp_trains_from_a_real_mcap_log_and_drives_an_episode(tmp_path):
    written = _log_real_transitions(tmp_path / "haven" / "log")
    data = cql.load_dataset([str(tmp_path / "haven")], max_transitions=10_000)
    assert data.seen + data.dropped == written and len(data) == data.seen > 0
    small = cql.load_dataset([str(tmp_path / "haven" / "log")], max_transitions=7, seed=1)
    assert len(small) == 7 and small.seen == data.seen  # a uniform subsample, still one pass over everything
    rows = {tuple(r) for r in data.arrays["state"].reshape(len(data), -1).tolist()}
    assert all(tuple(r) in rows for r in small.arrays["state"].reshape(7, -1).tolist())

    out = tmp_path / "encomp" / "checkpoint.pt"
    argv = ["--log", str(tmp_path / "haven"), "--out", str(out), "--updates", "40", "--batch-size", "32",
            "--hidden", "32", "--progress-every", "20"]  # fmt: skip
    assert cql.main(argv) == 0
    net = load_encomp(out)
    assert isinstance(net, EnCoMPQNetwork) and net.cfg == EnCoMPNetConfig(hidden=32)
    assert (out.parent / "run-cql.json").exists()
    policy = EnCoMPPolicy(checkpoint=str(out))
    world = World(WorldConfig(max_steps=40), 2, 0)
    metrics = run_low_level(world, policy)
    assert metrics["steps"] == 40 or metrics["success"]
    speeds = np.linalg.norm(np.diff(np.asarray(world.trajectory), axis=0), axis=1) / world.cfg.dt
    assert speeds.max() > 0.3  # it drives (v_max along a heading bin), whatever the barely trained net prefers
    assert cql.main(["--log", str(tmp_path / "missing"), "--out", str(out)]) == 2


def test_encomp_policy_acts_on_the_candidates_of_the_world():
    torch.manual_seed(0)
    net = EnCoMPQNetwork(EnCoMPNetConfig(hidden=16)).eval()
    with torch.no_grad():  # make bin 6 (south) the only choice, whatever the state
        net.mlp[-1].weight.zero_()
        net.mlp[-1].bias.copy_(torch.arange(8.0) == 6)
    policy = EnCoMPPolicy(model=net, decision_steps=2)
    world = World(WorldConfig(max_steps=10), 0, 0)
    u = policy.command(world)
    np.testing.assert_allclose(u, [0.0, -1.0], atol=1e-12)
    with pytest.raises(ValueError, match="checkpoint"):
        EnCoMPPolicy()
