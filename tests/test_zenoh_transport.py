"""Real Zenoh sessions on loopback: config rules, and every message path of SPEC section 4 end to end."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import zenoh

from common import wire
from common.config import ZenohConfig
from common.wire import Keys
from common.zenoh_session import ZenohSessionError, free_tcp_endpoint, open_session, wait_for_peer, zenoh_config

DEADLINE = 10.0  # generous: only bounds a hang, never asserts speed


def recv(handler: Any, timeout: float = DEADLINE) -> Any:
    """The next item of a channel-handler subscriber, or fail after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        item = handler.try_recv()
        if item is not None:
            return item
        time.sleep(0.002)
    pytest.fail(f"nothing received within {timeout} s")


def wait_matching(publisher: zenoh.Publisher) -> None:
    end = time.monotonic() + DEADLINE
    while not publisher.matching_status.matching:
        if time.monotonic() > end:
            pytest.fail("the subscriber never matched the publisher")
        time.sleep(0.002)


def json_of(config: zenoh.Config, key: str) -> str:
    return config.get_json(key).replace(" ", "")


@pytest.fixture
def zcfg() -> ZenohConfig:
    return ZenohConfig(namespace=f"haven/test-{uuid.uuid4().hex[:8]}", endpoint=free_tcp_endpoint())


@pytest.fixture
def sessions(zcfg: ZenohConfig) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    learner = open_session(zcfg, "learner")
    actor = open_session(zcfg, "actor")
    try:
        assert wait_for_peer(actor) and wait_for_peer(learner)
        yield learner, actor
    finally:
        actor.close()
        learner.close()


# --------------------------------------------------------------------------------------------- config rules


def test_default_config_rules(zcfg: ZenohConfig) -> None:
    learner = zenoh_config(zcfg, "learner")
    actor = zenoh_config(zcfg, "actor")
    assert json_of(learner, "listen/endpoints") == f'["{zcfg.endpoint}"]'
    assert json_of(learner, "connect/endpoints") == "[]"
    assert json_of(actor, "listen/endpoints") == "[]"
    assert json_of(actor, "connect/endpoints") == f'["{zcfg.endpoint}"]'
    for config in (learner, actor, zenoh_config(zcfg, "evaluator")):
        assert json_of(config, "mode") == '"peer"'
        assert json_of(config, "scouting/multicast/enabled") == "false"
        assert json_of(config, "scouting/gossip/enabled") == "false"


def test_connect_list_client_mode_and_overrides(zcfg: ZenohConfig) -> None:
    router = "tcp/127.0.0.1:7447"
    with_router = ZenohConfig(namespace=zcfg.namespace, endpoint=zcfg.endpoint, connect=(router,))
    assert json_of(zenoh_config(with_router, "learner"), "connect/endpoints") == f'["{router}"]'
    assert json_of(zenoh_config(with_router, "actor"), "connect/endpoints") == f'["{router}"]'
    client = zenoh_config(ZenohConfig(endpoint=router, mode="client"), "learner")
    assert json_of(client, "mode") == '"client"'
    assert json_of(client, "listen/endpoints") == "[]"
    assert json_of(client, "connect/endpoints") == f'["{router}"]'
    overridden = zenoh_config(zcfg, "actor", listen=["tcp/127.0.0.1:0"], connect=[])
    assert json_of(overridden, "listen/endpoints") == '["tcp/127.0.0.1:0"]'
    assert json_of(overridden, "connect/endpoints") == "[]"


def test_config_file_is_applied_with_only_explicit_overrides(tmp_path: Path, zcfg: ZenohConfig) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "// a deploy/ style file\n"
        "{ mode: 'client', connect: { endpoints: ['tcp/10.0.0.1:7447'] },\n"
        "  scouting: { multicast: { enabled: false } }, }\n"
    )
    from_file = ZenohConfig(namespace=zcfg.namespace, endpoint=zcfg.endpoint, mode="peer", config_file=str(path))
    config = zenoh_config(from_file, "learner")
    assert json_of(config, "mode") == '"client"'  # the file wins over ZenohConfig.mode
    assert json_of(config, "connect/endpoints") == '["tcp/10.0.0.1:7447"]'
    assert zcfg.endpoint not in config.get_json("listen/endpoints")
    assert json_of(zenoh_config(from_file, "actor", connect=[zcfg.endpoint]), "connect/endpoints") == (
        f'["{zcfg.endpoint}"]'
    )


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"mode": "router"}, "mode"),
        ({"endpoint": ""}, "endpoint is empty"),
        ({"endpoint": "127.0.0.1:7457"}, "invalid Zenoh configuration"),
        ({"config_file": "/nonexistent/zenoh.json5"}, "nonexistent"),
    ],
)
def test_bad_configs_raise_clear_errors(change: dict[str, Any], match: str) -> None:
    with pytest.raises(ZenohSessionError, match=match):
        zenoh_config(ZenohConfig(**change), "actor")


def test_empty_role_and_busy_port(zcfg: ZenohConfig) -> None:
    with pytest.raises(ZenohSessionError, match="role"):
        zenoh_config(zcfg, "")
    first = open_session(zcfg, "learner")
    try:
        with pytest.raises(ZenohSessionError, match="cannot open"):
            open_session(zcfg, "learner")
    finally:
        first.close()


def test_free_tcp_endpoint_format() -> None:
    endpoint = free_tcp_endpoint()
    host, port = endpoint.removeprefix("tcp/").split(":")
    assert endpoint.startswith("tcp/") and host == "127.0.0.1" and 0 < int(port) < 65536


# ---------------------------------------------------------------------------------------------- messaging


def test_transition_batch_arrives_intact(zcfg: ZenohConfig, sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    learner, actor = sessions
    keys = Keys(zcfg.namespace)
    subscriber = learner.declare_subscriber(keys.transitions_all)
    publisher = actor.declare_publisher(keys.transitions("actor-7"), congestion_control=zenoh.CongestionControl.BLOCK)
    wait_matching(publisher)
    sent = [wire.synthetic_transitions(np.random.default_rng(i), actor="actor-7", seq=i) for i in range(3)]
    for batch in sent:
        publisher.put(wire.encode_transitions(batch))
    for batch in sent:
        sample = recv(subscriber)
        actor_id = keys.actor_from_key(sample.key_expr)
        got = wire.decode_transitions(sample.payload.to_bytes(), history=3, expected_actor=actor_id)
        assert (got.actor, got.incarnation, got.seq) == (batch.actor, batch.incarnation, batch.seq)
        for name in wire.ARRAY_FIELDS:
            np.testing.assert_array_equal(getattr(got, name), getattr(batch, name), err_msg=name)


def test_weights_latest_queryable(zcfg: ZenohConfig, sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    learner, actor = sessions
    keys = Keys(zcfg.namespace)
    torch.manual_seed(0)
    model = torch.nn.TransformerEncoderLayer(d_model=64, nhead=4, dim_feedforward=128, batch_first=True)
    payload = wire.encode_weights(42, {"d_model": 64, "n_heads": 4}, model.state_dict())
    asked: list[str] = []

    def answer(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(query.key_expr, payload)

    queryable = learner.declare_queryable(keys.weights_latest, answer)
    try:
        end = time.monotonic() + DEADLINE
        replies: list[zenoh.Sample] = []
        while not replies and time.monotonic() < end:  # the queryable's declaration takes a moment to arrive
            replies = [r.ok for r in actor.get(keys.weights_latest, timeout=1.0) if r.ok is not None]
        assert len(replies) == 1
        assert str(replies[0].key_expr) == keys.weights_latest
        version, model_cfg, state = wire.decode_weights(replies[0].payload.to_bytes())
        assert (version, model_cfg) == (42, {"d_model": 64, "n_heads": 4})
        for name, tensor in model.state_dict().items():
            assert torch.equal(state[name], tensor), name
        assert asked and set(asked) == {keys.weights_latest}
        assert not list(actor.get(f"{zcfg.namespace}/weights/nothing-here", timeout=0.3))
    finally:
        queryable.undeclare()


def test_liveliness_tokens_appear_and_disappear(
    zcfg: ZenohConfig, sessions: tuple[zenoh.Session, zenoh.Session]
) -> None:
    learner, actor = sessions
    keys = Keys(zcfg.namespace)
    already = actor.liveliness().declare_token(keys.alive_actor("early"))
    watcher = learner.liveliness().declare_subscriber(keys.alive_actor_all, history=True)

    def next_event() -> tuple[zenoh.SampleKind, str]:
        sample = recv(watcher)
        return sample.kind, keys.actor_from_key(sample.key_expr)

    assert next_event() == (zenoh.SampleKind.PUT, "early")  # history: a token alive before the subscriber
    already.undeclare()
    assert next_event() == (zenoh.SampleKind.DELETE, "early")

    late = open_session(zcfg, "actor")
    try:
        assert wait_for_peer(late)
        late.liveliness().declare_token(keys.alive_actor("late"))
        assert next_event() == (zenoh.SampleKind.PUT, "late")
    finally:
        late.close()
    assert next_event() == (zenoh.SampleKind.DELETE, "late")  # session closed without undeclaring
    assert watcher.try_recv() is None
