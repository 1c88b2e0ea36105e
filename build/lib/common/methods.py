"""Every method of the paper's comparison, by its command-line name: the registry the config validates
against and ``actors.policies.make_policy`` builds from.

Each entry names the policy class as ``"module:Class"`` (a string, so nothing under ``actors/`` is imported
here: the config in ``common/`` checks names without loading any method). Low-level policies command the
agent every dt; subgoal policies choose candidates in ``HavenNavEnv`` (see ``actors.policies.base``).
"""

from __future__ import annotations

LOW_LEVEL = {
    "pf-fov": "actors.policies.pf_fov:PotentialFieldPolicy",
    "vfh": "actors.policies.vfh:VFHPlusPolicy",
    "dwa": "actors.policies.dwa:DWAPolicy",
    "greedy": "actors.policies.greedy:GreedyPolicy",
    "mppi": "actors.policies.mppi:MPPIPolicy",
    "lstm": "actors.policies.lstm:LSTMPolicy",
    "encomp": "actors.policies.encomp:EnCoMPPolicy",
}
SUBGOAL = {
    "haven": "actors.policies.haven:HavenPolicy",
    "haven-paper": "actors.policies.haven:HavenPolicy",
    "haven-k1": "actors.policies.haven:HavenPolicy",
    "oracle": "actors.policies.oracle:OraclePolicy",
    "goal": "actors.policies.goal:GoalPolicy",
    "route": "actors.policies.route:RoutePolicy",
    "lstm-mpc": "actors.policies.lstm_mpc:LSTMMPCPolicy",
}
METHODS = tuple(LOW_LEVEL) + tuple(SUBGOAL)


def is_subgoal_policy(name: str) -> bool:
    if name not in LOW_LEVEL and name not in SUBGOAL:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(METHODS)}")
    return name in SUBGOAL
