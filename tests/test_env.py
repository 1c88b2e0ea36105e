"""actors/env.py: HavenNav-v0, one step per high-level decision (SPEC sections 2 and 3)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from actors.controller import PotentialFieldController
from actors.env import HavenNavEnv
from actors.smdp import REWARD_TERMS
from actors.world import World
from common.config import EnvConfig, RewardConfig, WorldConfig, paper_env

OPTIONS = {"map_seed": 3, "episode_seed": 1}
PAPER = paper_env(EnvConfig())
"""SPEC sections 2-3 as written: obstacle candidates that end a decision when reached, the paper's reward."""


def config(**world) -> EnvConfig:
    return dataclasses.replace(EnvConfig(), world=dataclasses.replace(WorldConfig(), **world))


def test_gymnasium_env_checker_passes_on_the_env_gymnasium_makes():
    env = gym.make("HavenNav-v0", render_mode="rgb_array")
    assert isinstance(env.unwrapped, HavenNavEnv)
    check_env(env.unwrapped)  # the checker wants the env without make's wrappers
    env.reset(seed=0)
    assert env.render().ndim == 3


def test_importing_the_package_registers_the_envs_without_loading_torch():
    """Fresh interpreters, as a user's script starts: `import actors` or the "actors:" prefix is enough."""
    scripts = [
        """import sys, actors, gymnasium
assert "torch" not in sys.modules and "actors.env" not in sys.modules
assert gymnasium.spec("HeadingNav-v0").entry_point == "actors.heading_env:HeadingNavEnv"
gymnasium.make("HavenNav-v0")""",
        """import gymnasium; gymnasium.make("actors:HavenNav-v0")""",
    ]
    repo = Path(__file__).resolve().parents[1]
    for script in scripts:
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=repo, timeout=120)
        assert done.returncode == 0, done.stderr


def test_observations_and_reset_options():
    env = HavenNavEnv()
    obs, info = env.reset(options=OPTIONS)
    assert env.observation_space.contains(obs)
    assert obs["obs"].shape == (9, 3, 23) and obs["obs"].dtype == np.float32
    assert HavenNavEnv(PAPER).reset(options=OPTIONS)[0]["obs"].shape == (9, 3, 16)
    assert info["map_seed"] == 3 and info["episode_seed"] == 1 and info["prev_action"] is None
    np.testing.assert_array_equal(info["action_mask"], obs["obs_mask"].astype(bool))
    again, _ = env.reset(options=OPTIONS)
    for key in obs:
        np.testing.assert_array_equal(obs[key], again[key])
    other, _ = env.reset(options={**OPTIONS, "episode_seed": 2})
    assert not np.array_equal(obs["obs"], other["obs"])  # other enemies
    pooled = HavenNavEnv(map_seeds=[11, 12])
    assert {pooled.reset(seed=s)[1]["map_seed"] for s in range(8)} <= {11, 12}
    with pytest.raises(RuntimeError):
        HavenNavEnv().step(0)


def test_invalid_actions_fall_back_to_the_goal_and_are_flagged():
    env = HavenNavEnv()
    _, info = env.reset(options=OPTIONS)
    masked = np.flatnonzero(~info["action_mask"])
    assert len(masked), "the scene should have a masked slot"
    for action in (int(masked[0]), 99, -3, "two"):
        env.reset(options=OPTIONS)
        _, _, _, _, info = env.step(action)
        assert info["invalid_action"] and info["prev_action"] == 0
        np.testing.assert_array_equal(env.subgoals[-1], env.world.goal)
    env.reset(options=OPTIONS)
    _, _, _, _, info = env.step(np.int64(0))
    assert not info["invalid_action"]


class RecordingTracker:
    """HAVEN's controller as an explicit tracker, noting the collision count before every low-level step."""

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        self.world: World | None = None
        self.collisions: list[int] = []

    def __call__(self, world: World, target: np.ndarray) -> np.ndarray:
        if world is not self.world:
            wc = world.cfg
            self.world = world
            self.ctl = PotentialFieldController(self.cfg.controller, wc.v_max, wc.agent_radius, wc.bounds)
            self.collisions = []
        self.collisions.append(world.collision_steps)
        return self.ctl.force(world.position, target, world.obstacles, world.enemies, world.enemy_velocity, world.seeing)


def expected_decision(env: HavenNavEnv, t0: int, tau: int, target, approach, is_goal: bool, collisions: list[int]):
    """The decision's discounted return, recomputed from the world's trace."""
    rc, cc, world = env.config.reward, env.config.candidates, env.world
    traj = np.asarray(world.trajectory)
    counts = collisions[t0 : t0 + tau] + [world.collision_steps]
    ret, undiscounted = 0.0, 0.0
    paper = rc.shaping == "paper"
    diagonal = math.dist(world.cfg.bounds[:2], world.cfg.bounds[2:])
    for j in range(1, tau + 1):
        p0, p1 = traj[t0 + j - 1], traj[t0 + j]
        if paper:
            r = rc.w_progress * (math.dist(p0, target) - math.dist(p1, target))
            r += rc.w_goal_progress * (math.dist(p0, world.goal) - math.dist(p1, world.goal))
        else:  # gamma Phi(s') - Phi(s), Phi = w (D - d_goal)
            r = rc.w_potential * (rc.gamma * (diagonal - math.dist(p1, world.goal)) - (diagonal - math.dist(p0, world.goal)))
        r -= rc.w_exposed * world.exposed_trace[t0 + j]
        r -= rc.w_collision * (counts[j] - counts[j - 1])
        r -= rc.w_time
        last = j == tau
        reached_goal = math.dist(p1, world.goal) <= world.cfg.goal_radius
        if last and reached_goal:
            r += rc.b_goal
        elif last and paper and not is_goal and (
            math.dist(p1, target) <= cc.subgoal_reached or math.dist(p1, approach) <= cc.approach_reached
        ):
            r += rc.b_subgoal
        if last and world.t >= world.cfg.max_steps and not reached_goal:
            r += rc.p_fail
        ret += rc.gamma ** (j - 1) * r
        undiscounted += r
    return ret, undiscounted


@pytest.mark.parametrize("cfg", [PAPER, EnvConfig()], ids=["paper", "default"])
@pytest.mark.parametrize("map_seed", [3, 8])
def test_rewards_discount_and_cost_bookkeeping(map_seed, cfg):
    tracker = RecordingTracker(cfg)
    env = HavenNavEnv(cfg, tracker=tracker)
    obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": 0})
    rng = np.random.default_rng(map_seed)
    done, total, cost = False, 0.0, 0.0
    while not done:
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        target, approach = env.cands.points[action].copy(), env.cands.approach[action].copy()
        t0 = env.world.t
        obs, reward, terminated, truncated, info = env.step(action)
        tau = info["tau"]
        assert env.world.t == t0 + tau and 1 <= tau <= env.config.candidates.decision_steps
        assert set(info["rewards"]) == set(REWARD_TERMS)
        ret, undiscounted = expected_decision(env, t0, tau, target, approach, action == 0, tracker.collisions)
        assert reward == pytest.approx(ret, abs=1e-9)
        assert sum(info["rewards"].values()) == pytest.approx(undiscounted, abs=1e-9)
        assert info["discount"] == pytest.approx(cfg.reward.gamma**tau)
        exposed = sum(env.world.exposed_trace[t0 + 1 : t0 + tau + 1])
        assert info["cost"] == pytest.approx(exposed * env.world.cfg.dt)
        assert env.observation_space.contains(obs)
        total += sum(info["rewards"].values())
        cost += info["cost"]
        done = terminated or truncated
        assert ("episode_metrics" in info) == done
    m = info["episode_metrics"]
    assert m["return"] == pytest.approx(total)
    assert m["exposure"] == pytest.approx(cost)
    assert m["decisions"] == env.decisions
    assert set(env.world.metrics()) <= set(m)


def test_subgoal_reached_ends_the_decision():
    env = HavenNavEnv(PAPER)
    cc, rc = env.config.candidates, env.config.reward
    for map_seed in range(40):
        obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": 0})
        valid = [i for i in np.flatnonzero(info["action_mask"]) if i > 0]
        close = [i for i in valid if math.dist(env.world.position, env.cands.approach[i]) < 3.0]
        if close:
            break
    else:
        pytest.fail("no map with a near valid obstacle candidate")
    action = close[0]
    target, approach = env.cands.points[action].copy(), env.cands.approach[action].copy()
    _, _, terminated, truncated, info = env.step(action)
    assert info["tau"] < cc.decision_steps and not (terminated or truncated)
    pos = env.world.position
    assert math.dist(pos, target) <= cc.subgoal_reached or math.dist(pos, approach) <= cc.approach_reached
    assert info["rewards"]["subgoal"] == rc.b_subgoal
    before = np.asarray(env.world.trajectory)[-2]
    assert math.dist(before, target) > cc.subgoal_reached and math.dist(before, approach) > cc.approach_reached


def test_waiting_lasts_h_steps_and_stays_near_where_it_began():
    base = EnvConfig()
    env = HavenNavEnv(dataclasses.replace(base, candidates=dataclasses.replace(base.candidates, wait=True)))
    waited = still = 0
    for map_seed in range(3):
        obs, info = env.reset(options={"map_seed": map_seed, "episode_seed": 0})
        assert obs["obs"].shape == (9, 3, 23)
        for _ in range(3):
            if not info["action_mask"][1]:
                break
            start = env.world.position.copy()
            _, _, terminated, truncated, info = env.step(1)
            assert not (terminated or truncated) and info["tau"] == base.candidates.decision_steps
            moved = math.dist(start, env.world.position)
            assert moved < 2.0, "it waits near the point, dodging at most"
            assert info["prev_action"] == 1, "the wait candidate keeps its slot and identity"
            waited += 1
            still += moved == 0.0
    assert waited >= 3 and still >= waited // 2, "with no cone coming it does not move at all"


def test_goal_episode_metrics_at_the_end():
    env = HavenNavEnv()
    env.reset(options=OPTIONS)
    steps, decisions, done = 0, 0, False
    while not done:
        _, reward, terminated, truncated, info = env.step(0)
        steps += info["tau"]
        decisions += 1
        done = terminated or truncated
    assert terminated and not truncated and info["is_success"]
    assert info["rewards"]["goal"] == env.config.reward.b_goal
    m = info["episode_metrics"]
    assert m["success"] == 1.0 and m["steps"] == steps and m["decisions"] == decisions
    assert m["time_to_goal"] == pytest.approx(steps * env.world.cfg.dt)
    with pytest.raises(RuntimeError):
        env.step(0)


def test_timeout_is_a_truncation_with_the_failure_penalty():
    H = EnvConfig().candidates.decision_steps
    env = HavenNavEnv(config(max_steps=H + 5))
    env.reset(options=OPTIONS)
    _, _, terminated, truncated, info = env.step(0)
    assert not (terminated or truncated) and info["tau"] == H
    _, _, terminated, truncated, info = env.step(0)
    assert truncated and not terminated and info["tau"] == 5
    assert info["rewards"]["timeout"] == env.config.reward.p_fail
    m = info["episode_metrics"]
    assert m["success"] == 0.0 and math.isnan(m["time_to_goal"]) and m["steps"] == H + 5


def test_history_in_the_observation():
    env = HavenNavEnv()
    C, F = env.config.candidates.max_candidates, env.n_features
    obs, info = env.reset(options=OPTIONS)
    assert obs["pad_mask"].tolist() == [0, 0, 1]
    np.testing.assert_array_equal(obs["obs"][:, :2], 0.0)
    chosen = []
    for expected_pad in ([0, 1, 1], [1, 1, 1], [1, 1, 1]):
        action = int(np.flatnonzero(info["action_mask"])[-1])
        chosen.append(obs["obs"][action, -1].copy())  # the candidate's features as chosen
        obs, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
        assert obs["pad_mask"].tolist() == expected_pad
        for back, feat in enumerate(reversed(chosen[-2:]), start=2):
            np.testing.assert_array_equal(obs["obs"][:, -back], np.broadcast_to(feat, (C, F)))
        np.testing.assert_array_equal(obs["obs"][:, -1], env.features)
    k1 = dataclasses.replace(EnvConfig(), candidates=dataclasses.replace(EnvConfig().candidates, history=1))
    env1 = HavenNavEnv(k1)
    obs, _ = env1.reset(options=OPTIONS)
    assert obs["obs"].shape == (C, 1, F) and obs["pad_mask"].tolist() == [1]
    obs, *_ = env1.step(0)
    assert env1.observation_space.contains(obs)


def test_gamma_one_return_is_the_sum_of_the_terms():
    cfg = dataclasses.replace(EnvConfig(), reward=RewardConfig(gamma=1.0))
    env = HavenNavEnv(cfg)
    env.reset(options=OPTIONS)
    _, reward, *_, info = env.step(0)
    assert info["discount"] == 1.0
    assert reward == pytest.approx(sum(info["rewards"].values()), abs=1e-9)


def test_rgb_render():
    env = HavenNavEnv(render_mode="rgb_array")
    env.reset(options=OPTIONS)
    env.step(0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10  # a picture, not a blank
    assert HavenNavEnv().render() is None
