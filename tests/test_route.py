"""The route selector: the cheapest straight route by the lookahead features, in real episodes."""

from __future__ import annotations

import pytest

from actors.env import HavenNavEnv
from actors.policies import make_policy
from actors.policies.goal import GoalPolicy
from actors.policies.route import RoutePolicy
from actors.rollout import policy_env, run_episode
from common.config import EnvConfig
from common.features import VIA_SEEN, VIA_TIME


def test_route_takes_the_cheapest_valid_route_each_decision():
    policy = make_policy("route")
    env = HavenNavEnv(policy_env(policy, EnvConfig()))
    obs, info = env.reset(options={"map_seed": 5, "episode_seed": 1})
    for _ in range(30):
        f, valid = env.features, env.cands.mask
        cost = f[:, VIA_SEEN] + 0.1 * f[:, VIA_TIME]
        choice = policy.select(obs, info)
        assert valid[choice] and cost[choice] == cost[valid].min()
        obs, _, terminated, truncated, info = env.step(choice)
        if terminated or truncated:
            break
    assert env.config.candidates.features == "lookahead"


def test_route_with_time_alone_is_the_goal_selector():
    # The straight line to the goal is the shortest route, so an overwhelming time weight always takes it:
    # the episode is the goal selector's, metric for metric. At the default weight it detours somewhere.
    env = EnvConfig()
    units = [(m, 0) for m in range(6)]
    for m, e in units:
        assert run_episode(RoutePolicy(w_time=1e6), True, env, m, e) == run_episode(GoalPolicy(), True, policy_env(RoutePolicy(), env), m, e)
    assert any(run_episode(RoutePolicy(), True, env, m, e) != run_episode(GoalPolicy(), True, env, m, e) for m, e in units)


def test_route_refuses_a_negative_time_weight():
    with pytest.raises(ValueError, match="w_time"):
        RoutePolicy(w_time=-1.0)
