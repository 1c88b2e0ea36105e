"""Every method of the paper's comparison, built by its command-line name (the registry is
`common.methods`).

Low-level policies command the agent every dt; subgoal policies choose candidates in `HavenNavEnv`
(see `actors.policies.base`). Imports are lazy so a method's dependencies load only when it is used.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any

from common.methods import LOW_LEVEL, METHODS, SUBGOAL, is_subgoal_policy

__all__ = ["LOW_LEVEL", "METHODS", "SUBGOAL", "act_single_threaded", "is_subgoal_policy", "make_policy"]


def make_policy(name: str, **kwargs: Any):
    """Build a policy by name; kwargs go to its constructor."""
    is_subgoal_policy(name)
    module, cls = (LOW_LEVEL.get(name) or SUBGOAL[name]).split(":")
    if cls == "HavenPolicy":  # one class, several configurations: the name says which
        kwargs = {"method": name, **kwargs}
    return getattr(importlib.import_module(module), cls)(**kwargs)


def act_single_threaded() -> None:
    """One intra-op torch thread for acting, if torch is loaded (a learned method's policy loads it). A decision
    is one forward pass on one observation, bound by op dispatch, and a second thread only contends with the
    world, the features and any other process (bench/act_threads.py; figures in docs/3d-transfer.md)."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)
