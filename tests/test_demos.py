"""Demonstrations (DQfD) by the oracle and by route: recorded by `python -m actors.demos` in real worlds, checked and sampled by
the learner, and the large-margin loss of the Double-DQN update on real torch models."""

from __future__ import annotations

import dataclasses
import json
import threading

import numpy as np
import pytest
import torch

from actors.actor import training_env_config
from actors.demos import DemosConfig, episode_seeds, main as demos_main, record, record_episode
from actors.policies.oracle import OraclePolicy
from actors.rollout import make_env
from common.demo_file import read_demo_file
from common.features import feature_names
from common.config import ActorConfig, ConfigError, DemoConfig, EnvConfig, LearnerConfig, WorldConfig, parse_cli
from common.link import LocalLink
from common.networks import build_model
from learner.__main__ import run
from learner.demos import DemoFileError, Demonstrations, resolve_demos
from learner.dqn import DoubleDQN
from learner.learner import Learner
from tests.test_training import small_config

SHORT_WORLD = WorldConfig(max_steps=120)


def demos_config(out, **overrides) -> DemosConfig:
    """Two short oracle episodes: enough decisions to check, a few seconds of CPU."""
    actor = ActorConfig(env=EnvConfig(world=SHORT_WORLD))
    return dataclasses.replace(DemosConfig(out=str(out), episodes=2, workers=1, progress=False, actor=actor), **overrides)


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "oracle.npz"
    summary = record(demos_config(path))
    return path, summary


def learner_for(run_dir, demo_path, **demos) -> Learner:
    cfg = small_config(run_dir, demos=DemoConfig(path=str(demo_path), **demos))
    cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, env=EnvConfig(world=SHORT_WORLD)))
    return Learner(cfg, LocalLink(), run_dir)


def rewrite(src, dst, change) -> None:
    """A copy of demonstration file ``src`` with ``change(arrays, meta)`` applied."""
    with np.load(src) as archive:
        arrays = {name: archive[name].copy() for name in archive.files}
    meta = json.loads(str(arrays.pop("meta")))
    change(arrays, meta)
    np.savez(dst, meta=np.array(json.dumps(meta)), **arrays)


def test_recorded_demonstrations_are_valid_oracle_decisions_on_training_maps(demo_file, tmp_path):
    path, summary = demo_file
    learner = learner_for(tmp_path / "run", path)
    demos = learner.demos
    assert len(demos) == summary["transitions"] > 2
    assert demos.meta["episodes"] == 2 and (path.parent / "run-demos.json").exists()
    items = demos.items
    rows = np.arange(len(demos))
    assert items["obs_mask"][rows, items["action"]].all()  # the expert chose a valid candidate every time
    assert items["terminal"].sum() + items["truncated"].sum() == 2  # each episode ends once
    seeds = episode_seeds(demos_config(path))
    assert all(m >= 1000 for m, _ in seeds)  # training maps, never the evaluation (0..99) or validation ones
    first, _ = record_episode(demos_config(path), *seeds[0])  # the file's first episode, recorded again
    for name in learner.fields:
        np.testing.assert_array_equal(items[name][: len(first["action"])], first[name], err_msg=name)
    batch = demos.sample(16)
    assert all(batch[name].shape[1:] == items[name].shape[1:] and len(batch[name]) == 16 for name in items)


def test_the_file_does_not_depend_on_the_worker_count(demo_file, tmp_path):
    path, _ = demo_file
    other = tmp_path / "two-workers.npz"
    record(demos_config(other, workers=2))
    with np.load(path) as a, np.load(other) as b:
        for name in a.files:
            if name != "meta":
                np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a, m: m.update(version=99), "version"),
        (lambda a, m: m["pipeline"]["candidates"].update(decision_steps=20), "another pipeline"),
        (lambda a, m: a["item/obs"].__setitem__((0, 0, 0, 0), np.nan), "NaN"),
        (lambda a, m: a.__setitem__("item/obs", a["item/obs"][:, :, :, :5]), "obs is float32"),
        (lambda a, m: a.__setitem__("item/action", np.full_like(a["item/action"], 99)), "not a valid candidate"),
        (lambda a, m: a.pop("item/reward"), "item/reward"),
    ],
    ids=["version", "pipeline", "nan", "shape", "action", "missing"],
)
def test_a_demonstration_file_that_does_not_fit_is_refused_whole(demo_file, tmp_path, change, message):
    path, _ = demo_file
    bad = tmp_path / "bad.npz"
    rewrite(path, bad, change)
    with pytest.raises(ConfigError, match=message):
        learner_for(tmp_path / "run", bad)


def test_garbage_and_missing_files_are_clear_errors(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip archive")
    with pytest.raises(ConfigError, match="not a readable demonstration file"):
        learner_for(tmp_path / "a", junk)
    with pytest.raises(ConfigError, match="not a readable demonstration file"):
        learner_for(tmp_path / "b", tmp_path / "missing.npz")
    with pytest.raises(DemoFileError):
        Demonstrations(junk, {}, {}, 0)


def test_the_margin_loss_makes_the_demonstrated_candidate_the_greedy_one(demo_file, tmp_path):
    path, _ = demo_file
    torch.manual_seed(0)
    learner = learner_for(tmp_path, path)
    items = learner.demos.items
    n = len(learner.demos)
    dqn = DoubleDQN(build_model(learner.cfg.model), learner.cfg.dqn, DemoConfig(margin=0.8, weight=10.0))

    def greedy_agrees() -> float:
        with torch.no_grad():
            q = dqn.online(torch.as_tensor(items["obs"]), torch.as_tensor(items["pad_mask"]).bool())
        q = q.masked_fill(~torch.as_tensor(items["obs_mask"]).bool(), -torch.inf)
        return float((q.argmax(1).numpy() == items["action"]).mean())

    before = greedy_agrees()
    first = dqn.update(items, np.ones(n, np.float32), np.ones(n, bool))
    for _ in range(150):
        last = dqn.update(items, np.ones(n, np.float32), np.ones(n, bool))
    assert last.margin_loss < first.margin_loss
    after = greedy_agrees()
    assert after >= 0.9 and after > before
    plain = dqn.update(items, np.ones(n, np.float32))
    assert np.isnan(plain.margin_loss)  # no demonstrations in the batch: no margin term
    with pytest.raises(ValueError, match="demo flags"):
        dqn.update(items, np.ones(n, np.float32), np.ones(n + 1, bool))


def test_mixed_batches_and_pretraining(demo_file, tmp_path):
    path, _ = demo_file
    learner = learner_for(tmp_path / "run", path, ratio=0.25, pretrain_updates=7)
    assert learner.demo_batch == 16  # a quarter of the default 64
    assert learner.pretrain() == 7 and learner.dqn.updates == 7
    assert learner.pretrain() == 0  # done once: a resumed run does not pre-train again
    assert not np.isnan(learner.last_result.margin_loss)
    assert learner.limiter.samples == 0  # pre-training samples no replay

    # Fill the replay with the demonstrations' own rows (as if actors had sent them), then train mixed.
    items = {name: learner.demos.items[name] for name in learner.fields}
    while len(learner.replay) < learner.cfg.replay.min_size:
        learner.replay.add(items, np.ones(len(items["action"]), np.float32))
        learner.limiter.on_insert(len(items["action"]))
    done = learner.train(max_updates=3)
    assert done >= 1
    assert learner.limiter.samples == done * 48  # only the replay's rows count as its samples


def test_pretraining_happens_before_the_actor_and_resume_keeps_the_count(demo_file, tmp_path):
    path, _ = demo_file
    cfg = small_config(tmp_path / "run", serial=True, max_updates=12, demos=DemoConfig(path=str(path), pretrain_updates=10))
    cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, env=EnvConfig(world=SHORT_WORLD)))
    first = run(cfg, threading.Event())
    assert first.dqn.updates == 12 and first.demos is not None
    resumed = run(dataclasses.replace(cfg, resume=True, max_updates=14), threading.Event())
    assert resumed.dqn.updates == 14  # no second pre-training


def test_config_and_command_line_errors(demo_file, tmp_path, capsys):
    path, _ = demo_file
    with pytest.raises(ConfigError, match="--demos.ratio"):
        parse_cli(LearnerConfig, ["--demos.ratio", "1.0"], "")
    assert demos_main(["--out", str(path)]) == 2
    assert "exists" in capsys.readouterr().err
    assert demos_main(["--out", str(tmp_path / "x.npz"), "--actor.policy", "lstm"]) == 2
    assert "demonstrations are for the subgoal methods" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        demos_main(["--help"])
    out = capsys.readouterr().out
    assert "--episodes" in out and "--actor.train-map-seeds" in out


def test_demonstrations_by_the_rollout_oracle_choose_as_that_oracle_does(tmp_path):
    cfg = demos_config(tmp_path / "demos.npz", continuation=16)
    map_seed, episode_seed = episode_seeds(cfg)[0]
    items, _ = record_episode(cfg, map_seed, episode_seed)
    env = make_env(cfg.actor.policy, training_env_config(cfg.actor))
    obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": episode_seed})
    oracle = OraclePolicy(seed=cfg.seed, continuation=16)
    oracle.attach(env)
    chosen, done = [], False
    while not done:
        chosen.append(oracle.select(obs, info))
        obs, _, terminated, truncated, info = env.step(chosen[-1])
        done = terminated or truncated
    assert items["action"].tolist() == chosen
    plain, _ = record_episode(dataclasses.replace(cfg, continuation=0), map_seed, episode_seed)
    assert plain["action"].tolist() != chosen, "the continuation changes what the oracle demonstrates here"
    with pytest.raises(ConfigError, match="--continuation"):
        record(dataclasses.replace(cfg, continuation=-1))


def test_route_demonstrations_are_the_rule_over_the_recorded_features(tmp_path):
    cfg = demos_config(tmp_path / "route.npz", demonstrator="route")
    summary = record(cfg)
    assert summary["demonstrator"] == "route" and summary["transitions"] > 2
    _, items = read_demo_file(cfg.out)
    names = feature_names(EnvConfig().candidates.features)
    now = items["obs"][:, :, -1]
    cost = now[:, :, names.index("via_seen")] + cfg.w_time * now[:, :, names.index("via_time")]
    cost = np.where(items["obs_mask"].astype(bool), cost, np.inf)
    # Every label is a function of what the network is given: the cheapest valid candidate of its own features.
    assert (items["action"] == cost.argmin(1)).all()
    with pytest.raises(ConfigError, match="route reads a schema"):
        record(dataclasses.replace(cfg, out=str(tmp_path / "paper.npz"), actor=ActorConfig(policy="haven-paper")))
    with pytest.raises(ConfigError, match="route has none"):
        record(dataclasses.replace(cfg, out=str(tmp_path / "x.npz"), continuation=8))
    with pytest.raises(ConfigError, match="--demonstrator"):
        record(dataclasses.replace(cfg, out=str(tmp_path / "y.npz"), demonstrator="expert"))


def test_the_learner_records_route_demonstrations_once_and_counts_their_time(tmp_path):
    cfg = small_config(tmp_path / "run", serial=True, max_updates=6,
                       demos=DemoConfig(route_episodes=2, workers=1, pretrain_updates=4))  # fmt: skip
    cfg = dataclasses.replace(cfg, actor=dataclasses.replace(cfg.actor, env=EnvConfig(world=SHORT_WORLD)))
    stopped = threading.Event()
    stopped.set()
    assert run(cfg, stopped) is None  # stopped while recording: no file, no training
    path = tmp_path / "run" / "demos" / "route.npz"
    assert not path.exists() and not (tmp_path / "run" / "checkpoint.pt").exists()

    first = run(cfg, threading.Event())
    assert first.dqn.updates == 6 and first.demos.meta["demonstrator"] == "route" and len(first.demos) > 2
    assert first.elapsed_before > 0  # the recording counts against --max-minutes
    recorded = path.stat().st_mtime_ns
    resumed = run(dataclasses.replace(cfg, resume=True, max_updates=8), threading.Event())
    assert resumed.dqn.updates == 8 and path.stat().st_mtime_ns == recorded  # reused, not recorded again


def test_by_default_the_learner_records_route_demonstrations_where_route_can_teach(caplog):
    """The default run (the quick start) records route's decisions; a file given, the paper's configuration,
    the heading method and a schema route does not read record none, and the log says why."""
    default = resolve_demos(LearnerConfig())
    assert default.demos == DemoConfig() and default.demos.route_episodes > 0 and default.demos.pretrain_updates > 0
    given = parse_cli(LearnerConfig, ["--demos.path", "oracle.npz"], "")
    assert resolve_demos(given).demos.route_episodes == 0  # the file is the run's demonstrations
    refused = {
        "trains as the paper did": ["--actor.policy", "haven-paper"],
        "commands headings": ["--actor.policy", "lstm", "--model.arch", "lstm"],
        "route reads a schema": ["--actor.env.candidates.features", "exposure"],
    }
    for why, flags in refused.items():
        caplog.clear()
        with caplog.at_level("INFO", logger="learner"):
            assert resolve_demos(parse_cli(LearnerConfig, flags, "")).demos.route_episodes == 0
        assert why in caplog.text


def test_the_learner_records_route_demonstrations_for_the_lstm_subgoal_baseline(tmp_path):
    """lstm-mpc chooses among HAVEN's candidates over a route schema: route can teach it as it teaches HAVEN."""
    cfg = small_config(tmp_path, serial=True, max_updates=4,
                       demos=DemoConfig(route_episodes=1, workers=1, pretrain_updates=2))  # fmt: skip
    actor = dataclasses.replace(cfg.actor, policy="lstm-mpc", env=EnvConfig(world=SHORT_WORLD))
    cfg = dataclasses.replace(cfg, actor=actor, model=dataclasses.replace(cfg.model, arch="lstm"))
    learner = run(cfg, threading.Event())
    assert learner.dqn.updates == 4 and learner.demos.meta["demonstrator"] == "route"
