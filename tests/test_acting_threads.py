"""Acting runs torch on one intra-op thread wherever a learned policy acts (actors/policies `act_single_threaded`;
bench/act_threads.py measures why): a local run and the bridge, as the training actors and evaluation workers."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from actors.__main__ import main as actors_main
from actors.bridge.__main__ import main as bridge_main
from common.zenoh_session import free_tcp_endpoint
from tests.test_cli_errors import dtqn_checkpoint  # noqa: F401 (a fixture: an untrained DTQN's checkpoint)


@pytest.fixture
def two_threads():
    """torch on two intra-op threads (the default on a multi-core machine; conftest sets one), restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_a_local_run_of_a_learned_policy_acts_on_one_thread(two_threads, dtqn_checkpoint: Path) -> None:
    argv = ["--policy", "haven", "--checkpoint", str(dtqn_checkpoint), "--episodes", "1", "--env.world.max-steps", "40"]
    assert actors_main(argv) == 0
    assert torch.get_num_threads() == 1


def test_the_bridge_acts_on_one_thread(two_threads, dtqn_checkpoint: Path) -> None:
    endpoint = free_tcp_endpoint()
    argv = ["--sim", "--max-periods", "3", "--zenoh.endpoint", endpoint, "--bridge.checkpoint", str(dtqn_checkpoint)]
    assert bridge_main(argv) == 0
    assert torch.get_num_threads() == 1
