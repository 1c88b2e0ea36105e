"""Every method of the paper's comparison, by its command-line name.

Low-level policies command the agent every dt; subgoal policies choose candidates in `HavenNavEnv`
(see `actors.policies.base`). Imports are lazy so a method's dependencies load only when it is used.
"""

from __future__ import annotations

import importlib
from typing import Any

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
    "lstm-mpc": "actors.policies.lstm_mpc:LSTMMPCPolicy",
}
METHODS = tuple(LOW_LEVEL) + tuple(SUBGOAL)


def is_subgoal_policy(name: str) -> bool:
    if name not in LOW_LEVEL and name not in SUBGOAL:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(METHODS)}")
    return name in SUBGOAL


def make_policy(name: str, **kwargs: Any):
    """Build a policy by name; kwargs go to its constructor."""
    is_subgoal_policy(name)
    module, cls = (LOW_LEVEL.get(name) or SUBGOAL[name]).split(":")
    if cls == "HavenPolicy":  # one class, several configurations: the name says which
        kwargs = {"method": name, **kwargs}
    return getattr(importlib.import_module(module), cls)(**kwargs)
