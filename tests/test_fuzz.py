"""Hostile input through real Zenoh sessions on 127.0.0.1, to a live learner and to an actor (SPEC section 4).

tests/test_wire.py checks the codec alone, message by message. Here a third-party session floods a running
Learner's transitions and episodes keys with thousands of hostile messages (random bytes, valid msgpack of
the wrong shape, wrong versions, wrong dtypes, NaN/inf, oversized batches, absurd values, ids with path
characters, batches claiming another actor's id), interleaved with valid ones, and checks that each hostile
message is dropped and counted under its reason (in ``learner.dropped`` and on ``NS/stats/learner``), that
none reaches replay or the MCAP log, that every valid one is accepted, and that the learner keeps training.
A rogue learner then feeds an actor's link hostile weights: each is refused and the actor acts on with the
weights it had. docs/reliability.md quotes the figures printed with ``pytest -s``.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import torch
import zenoh

from actors.actor import Actor
from common.config import LearnerConfig, ModelConfig, ZenohConfig
from common.link import ZenohActorLink, ZenohLearnerLink
from common.model import DTQN, model_to_dict
from common.wire import (
    ARRAY_FIELDS, DEFAULT_C, REASONS, Keys, WireError, decode_episode, decode_stats, decode_transitions, encode_episode,
    encode_transitions, encode_weights, synthetic_transitions,
)  # fmt: skip
from common.zenoh_session import free_tcp_endpoint, open_session, wait_for_peer
from learner.learner import Learner
from learner.log import McapRecorder, iter_log
from tests.test_training import small_config

pytestmark = pytest.mark.slow

DEADLINE_S = 60.0
BLOCK = zenoh.CongestionControl.BLOCK  # the attacker waits rather than have Zenoh drop its samples silently
GOOD = "fuzz-ok"
BAD = "fuzz-bad"
ROUNDS = 20
HOSTILE_PER_ROUND = 250
VALID_PER_ROUND = 10
BATCH = 8
Message = tuple[str, bytes, str | None]
"""(key below the namespace, payload, expected drop reason; None: whatever the codec says)."""


def pack(message: Any) -> bytes:
    return msgpack.packb(message, use_bin_type=True)


def unpacked(payload: bytes) -> dict[str, Any]:
    return msgpack.unpackb(payload, raw=False)


def with_array(message: dict[str, Any], name: str, change: Callable[[np.ndarray], None]) -> dict[str, Any]:
    """A copy of a raw transitions map whose array ``name`` was modified in place by ``change``."""
    spec = ARRAY_FIELDS[name]
    field = message[name]
    array = np.frombuffer(field["data"], dtype=spec.dtype).reshape(field["shape"]).copy()
    change(array)
    return {**message, name: {**field, "data": array.tobytes()}}


def valid_episode(actor: str, index: int) -> dict[str, Any]:
    return {
        "actor": actor, "episode": index, "map_seed": 5000 + index, "episode_seed": index, "policy": "haven",
        "policy_version": 1, "epsilon": 0.5, "success": False, "collision": False, "path_length": 12.5,
        "time_to_goal": None, "exposure": 1.25, "min_clearance": 0.4, "return": -20.0, "steps": 120,
        "decisions": 9,
    }  # fmt: skip


class Hostile:
    """Generators of hostile messages, each with the reason it must be dropped under."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.generators: list[Callable[[], Message]] = [
            self.random_bytes, self.truncated_batch, self.not_a_map, self.wrong_version, self.missing_field,
            self.wrong_dtype, self.wrong_shape, self.non_finite, self.absurd_value, self.bad_mask,
            self.bad_header, self.bad_actor_id, self.impostor, self.bad_key, self.oversized_claim,
            self.episode_random_bytes, self.episode_bad_field, self.episode_impostor, self.episode_bad_key,
        ]  # fmt: skip

    def _batch(self) -> dict[str, Any]:
        rng = self.rng
        batch = synthetic_transitions(rng, batch=int(rng.integers(1, 9)), actor=BAD, seq=int(rng.integers(1000)))
        return unpacked(encode_transitions(batch))

    def _pick(self, options: list[Any]) -> Any:
        return options[int(self.rng.integers(len(options)))]

    def random_bytes(self) -> Message:
        return f"transitions/{BAD}", self.rng.bytes(int(self.rng.integers(0, 4000))), None

    def truncated_batch(self) -> Message:
        payload = pack(self._batch())
        return f"transitions/{BAD}", payload[: int(self.rng.integers(0, len(payload)))], "not_msgpack"

    def not_a_map(self) -> Message:
        value = self._pick([7, -1, "transitions", [1, 2, 3], [[{"v": 1}]], None, True, 3.5, b"\x00" * 64])
        return f"transitions/{BAD}", pack(value), "not_map"

    def wrong_version(self) -> Message:
        message = self._batch()
        version = self._pick([0, 2, -1, 2**40, "1", 1.0, True, None, [1], {"v": 1}, "missing"])
        if version == "missing":
            del message["v"]
        else:
            message["v"] = version
        return f"transitions/{BAD}", pack(message), "version"

    def missing_field(self) -> Message:
        message = self._batch()
        del message[self._pick(["actor", "incarnation", "seq", "policy_version", *ARRAY_FIELDS])]
        return f"transitions/{BAD}", pack(message), "missing_key"

    def wrong_dtype(self) -> Message:
        message = self._batch()
        name = self._pick(list(ARRAY_FIELDS))
        dtype = self._pick(["<f8", ">f4", "<f2", "<i4", ">i8", "|i1", "float32", "O", 4])
        message[name] = {**message[name], "dtype": dtype}  # none of these is a schema dtype
        return f"transitions/{BAD}", pack(message), "dtype"

    def wrong_shape(self) -> Message:
        message = self._batch()
        name = self._pick([n for n in ARRAY_FIELDS if n != "action"])  # action's shape defines B
        field = message[name]
        shape = list(field["shape"])
        how = self._pick(["dim", "short_data", "rank", "negative", "not_list"])
        if how == "dim":
            shape[-1] += 1
            field = {**field, "shape": shape}
        elif how == "short_data":
            field = {**field, "data": field["data"][:-1]}
        elif how == "rank":
            field = {**field, "shape": [*shape, 1]}
        elif how == "negative":
            field = {**field, "shape": [-1, *shape[1:]]}
        else:
            field = {**field, "shape": "x".join(map(str, shape))}
        message[name] = field
        return f"transitions/{BAD}", pack(message), "shape"

    def non_finite(self) -> Message:
        bad = self._pick([math.nan, math.inf, -math.inf])
        name = self._pick(["obs", "next_obs", "reward", "discount", "priority"])

        def poison(array: np.ndarray) -> None:
            array.reshape(-1)[int(self.rng.integers(array.size))] = bad

        return f"transitions/{BAD}", pack(with_array(self._batch(), name, poison)), "non_finite"

    def absurd_value(self) -> Message:
        name, value = self._pick([
            ("reward", 1e6), ("reward", -3e38), ("discount", 0.0), ("discount", 1.5), ("discount", -0.5),
            ("priority", 0.0), ("priority", -1.0), ("action", -1), ("action", DEFAULT_C), ("action", 2**40),
            ("terminal", 2), ("truncated", 255),
        ])  # fmt: skip

        def set_first(array: np.ndarray) -> None:
            array[0] = value

        return f"transitions/{BAD}", pack(with_array(self._batch(), name, set_first)), "range"

    def bad_mask(self) -> Message:
        message = self._batch()
        how = self._pick(["value", "masked_action", "no_next"])
        if how == "value":
            name = self._pick(["obs_mask", "pad_mask", "next_obs_mask", "next_pad_mask"])
            return f"transitions/{BAD}", pack(with_array(message, name, lambda a: a.__setitem__((0, 0), 2))), "mask"
        if how == "masked_action":
            action = np.frombuffer(message["action"]["data"], dtype="<i8")
            message = with_array(message, "obs_mask", lambda a: a.__setitem__((0, int(action[0])), 0))
            return f"transitions/{BAD}", pack(message), "mask"
        message = with_array(message, "terminal", lambda a: a.__setitem__(0, 0))
        return f"transitions/{BAD}", pack(with_array(message, "next_obs_mask", lambda a: a.__setitem__(0, 0))), "mask"

    def bad_header(self) -> Message:
        field, value, reason = self._pick([
            ("seq", -1, "range"), ("seq", 2**64 - 1, "range"), ("seq", "7", "type"), ("seq", 1.5, "type"),
            ("policy_version", -5, "range"), ("policy_version", None, "type"), ("policy_version", True, "type"),
            ("reward", [0.0, 1.0], "type"), ("obs", b"\x00" * 64, "type"),  # arrays that are not ndarray maps
        ])  # fmt: skip
        message = self._batch()
        message[field] = value
        return f"transitions/{BAD}", pack(message), reason

    def bad_actor_id(self) -> Message:
        message = self._batch()
        field = self._pick(["actor", "incarnation"])
        message[field] = self._pick(["../../etc/passwd", "a/b", "*", "**", "", "x" * 65, "has space", "$x",
                                     "é", ".hidden", "-dash", "a?b", "a#b", "@admin", 42, None])
        return f"transitions/{BAD}", pack(message), "bad_actor_id"

    def impostor(self) -> Message:
        message = self._batch()
        message["actor"] = GOOD  # a valid batch under the good actor's name, sent on another actor's key
        return f"transitions/{BAD}", pack(message), "bad_actor_id"

    def bad_key(self) -> Message:
        chunk = self._pick(["has space", "é", ".hidden", "-dash", "*", "x" * 65])
        return f"transitions/{chunk}", pack(self._batch()), "bad_actor_id"

    def oversized_claim(self) -> Message:
        message = self._batch()
        message["action"] = {**message["action"], "shape": [int(self.rng.integers(4097, 2**31))]}
        return f"transitions/{BAD}", pack(message), "oversized"

    def episode_random_bytes(self) -> Message:
        return f"episodes/{BAD}", self.rng.bytes(int(self.rng.integers(0, 600))), None

    def episode_bad_field(self) -> Message:
        summary = valid_episode(BAD, int(self.rng.integers(1000)))
        field, value, reason = self._pick([
            ("v", 2, "version"), ("actor", "../x", "bad_actor_id"), ("policy", "a/b", "bad_actor_id"),
            ("epsilon", 1.5, "range"), ("epsilon", math.nan, "non_finite"), ("path_length", -1.0, "range"),
            ("exposure", math.inf, "non_finite"), ("return", -math.inf, "non_finite"), ("success", 1, "type"),
            ("time_to_goal", 3.0, "range"), ("steps", -3, "range"), ("steps", 1.5, "type"),
            ("episode", "1", "type"), ("map_seed", None, "missing_key"), ("min_clearance", "far", "type"),
        ])  # fmt: skip
        message = {"v": 1, **summary}
        if reason == "missing_key":
            del message[field]
        else:
            message[field] = value
        return f"episodes/{BAD}", pack(message), reason

    def episode_impostor(self) -> Message:
        return f"episodes/{BAD}", encode_episode(valid_episode(GOOD, 0)), "bad_actor_id"

    def episode_bad_key(self) -> Message:
        chunk = self._pick(["has space", "é", "*", "x" * 65])
        return f"episodes/{chunk}", encode_episode(valid_episode(BAD, 0)), "bad_actor_id"

    def next(self) -> Message:
        return self.generators[int(self.rng.integers(len(self.generators)))]()


def codec_reason(key: str, payload: bytes) -> str:
    """What the codec says of a payload whose reason the generator cannot know in advance (random bytes)."""
    try:
        if key.startswith("transitions/"):
            decode_transitions(payload, history=3, expected_actor=BAD)
        else:
            decode_episode(payload)
    except WireError as exc:
        return exc.reason
    pytest.fail(f"random bytes decoded as a valid message: {payload[:40]!r}")


@pytest.fixture
def live_learner(tmp_path: Path) -> Iterator[tuple[Learner, zenoh.Session, Keys]]:
    """A Learner behind a real listening ZenohLearnerLink with an MCAP recorder, and a third-party session.
    Torch runs on cfg.torch_threads meanwhile, as in `python -m learner` (two threads on two busy cores make
    an update ~20x slower here)."""
    threads = torch.get_num_threads()
    zcfg = ZenohConfig(namespace=f"haven/fuzz-{os.getpid()}", endpoint=free_tcp_endpoint())
    cfg: LearnerConfig = small_config(tmp_path, zenoh=zcfg)
    keys = Keys(zcfg.namespace)
    learner_session = open_session(zcfg, "learner")
    link = ZenohLearnerLink(learner_session, keys)
    recorder = McapRecorder(tmp_path / "log")
    attacker = open_session(zcfg, "attacker")
    try:
        torch.set_num_threads(cfg.torch_threads)
        assert wait_for_peer(attacker)
        learner = Learner(cfg, link, tmp_path, recorder)
        learner.publish_weights()
        yield learner, attacker, keys
    finally:
        attacker.close()
        recorder.close()
        link.close()
        learner_session.close()
        torch.set_num_threads(threads)


def test_hostile_flood_is_dropped_and_counted_and_valid_messages_all_get_through(live_learner, tmp_path: Path) -> None:
    learner, attacker, keys = live_learner
    stats_seen: list[bytes] = []
    stats_sub = attacker.declare_subscriber(keys.stats_learner, lambda s: stats_seen.append(s.payload.to_bytes()))
    rng = np.random.default_rng(20241214)
    hostile = Hostile(rng)
    expected: Counter[str] = Counter()
    valid_rewards: list[np.ndarray] = []
    valid_seqs: list[int] = []
    sent_episodes = 0
    sent = 0

    def put(key: str, payload: bytes) -> None:
        attacker.put(f"{keys.namespace}/{key}", payload, congestion_control=BLOCK)

    def handled() -> int:
        return sum(learner.dropped.values()) + learner.accepted // BATCH + learner.episodes

    # Two whole batches beyond any bound, once each: the payload size check, and B > max_batch.
    # (The second at the paper's small candidate tensors, 14 MB: it is refused for its batch size alone.)
    too_many = synthetic_transitions(rng, batch=4097, n_candidates=9, n_features=16, actor=BAD)
    for payload in (b"\x00" * (48 << 20), encode_transitions(too_many)):
        put(f"transitions/{BAD}", payload)
        expected["oversized"] += 1
        sent += 1
    for round_ in range(ROUNDS):
        for i in range(HOSTILE_PER_ROUND):
            key, payload, reason = hostile.next()
            expected[reason or codec_reason(key, payload)] += 1
            put(key, payload)
            sent += 1
            if i % (HOSTILE_PER_ROUND // VALID_PER_ROUND) == 0:
                seq = len(valid_seqs)
                batch = synthetic_transitions(rng, batch=BATCH, actor=GOOD, incarnation="f00d", seq=seq)
                put(f"transitions/{GOOD}", encode_transitions(batch))
                valid_rewards.append(batch.reward)
                valid_seqs.append(seq)
                put(f"episodes/{GOOD}", encode_episode(valid_episode(GOOD, sent_episodes)))
                sent_episodes += 1
                sent += 2
        deadline = time.monotonic() + DEADLINE_S
        while handled() < sent:  # drain each round, so the bounded inbox never overflows
            assert time.monotonic() < deadline, f"round {round_}: {handled()} of {sent} messages handled; dropped {dict(learner.dropped)}, accepted {learner.accepted}, episodes {learner.episodes}, expected {dict(expected)}"
            if not learner.ingest():
                time.sleep(0.005)
        learner.train(max_updates=2)  # and learn from what got through
    learner.report()
    deadline = time.monotonic() + DEADLINE_S
    while not stats_seen:
        assert time.monotonic() < deadline, "no stats message"
        time.sleep(0.01)
    stats_sub.undeclare()
    stats = decode_stats(stats_seen[-1])

    assert learner.link.dropped == 0, "the inbox overflowed: the test flooded faster than it drained"
    assert dict(learner.dropped) == {reason: expected.get(reason, 0) for reason in REASONS}
    assert stats["learner.dropped"] == sum(expected.values())
    per_reason = {name: n for name, n in stats.items() if name.startswith("dropped.")}
    assert per_reason == {f"dropped.{reason}": n for reason, n in expected.items()}
    # Every valid message was accepted, and nothing else reached replay or the log.
    assert learner.accepted == len(replay_rewards(learner, tmp_path)) == len(valid_seqs) * BATCH
    assert np.array_equal(np.sort(replay_rewards(learner, tmp_path)), np.sort(np.concatenate(valid_rewards)))
    assert learner.episodes == sent_episodes
    assert learner.dqn.updates > 0 and all(torch.isfinite(p).all() for p in learner.dqn.online.parameters())
    learner.recorder.flush()
    logged = [r.data for r in iter_log(tmp_path / "log", kinds=("transitions", "episode"))]
    assert sorted(int(r["seq"]) for r in logged if "seq" in r) == valid_seqs
    assert {r["actor"] for r in logged} == {GOOD} and len(logged) == len(valid_seqs) + sent_episodes
    hostile_total = sum(expected.values())
    print(f"\n[figure] fuzz: {hostile_total} hostile messages sent, {hostile_total} dropped and counted by reason "
          f"({', '.join(f'{r} {n}' for r, n in expected.most_common())}); 0 reached replay; "
          f"{len(valid_seqs)} valid batches and {sent_episodes} episodes interleaved, all accepted; "
          f"{learner.dqn.updates} updates meanwhile")


def replay_rewards(learner: Learner, tmp_path: Path) -> np.ndarray:
    """The reward column of everything in replay, read back from the replay's own save file."""
    learner.replay.save(tmp_path / "replay.npz")
    with np.load(tmp_path / "replay.npz") as saved:
        return saved["item/reward"]


# ------------------------------------------------------------------------------------------ weights


class RogueLearner:
    """A session that plays the learner for an actor: liveliness token, weights broadcasts and a
    ``weights/latest`` queryable that answers with whatever was published last, hostile or not."""

    def __init__(self, zcfg: ZenohConfig, keys: Keys) -> None:
        self.session = open_session(zcfg, "learner")
        self.keys = keys
        self.latest = b""
        self._queryable = self.session.declare_queryable(keys.weights_latest, self._on_query)
        self._token = self.session.liveliness().declare_token(keys.alive_learner)

    def _on_query(self, query: zenoh.Query) -> None:
        if self.latest:
            query.reply(query.key_expr, self.latest)

    def publish(self, payload: bytes) -> None:
        self.latest = payload
        self.session.put(self.keys.weights, payload, congestion_control=BLOCK)

    def close(self) -> None:
        self._token.undeclare()
        self._queryable.undeclare()
        self.session.close()


class _Evil:
    """Unpickling this would run a shell command: weights_only loading must refuse it."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return os.system, (f"touch {self.marker}",)


def torch_bytes(obj: Any) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def hostile_weights(
    model_cfg: ModelConfig, state_dict: dict[str, torch.Tensor], marker: Path, rng: np.random.Generator
) -> dict[str, bytes]:
    """Named hostile weights payloads, each claiming version 2."""
    model = model_to_dict(model_cfg)
    good = unpacked(encode_weights(2, model, state_dict))
    blob = good["state_dict"]
    nan_state = {k: v.clone() for k, v in state_dict.items()}
    next(iter(nan_state.values())).view(-1)[0] = math.nan
    wrong_shapes = {k: torch.zeros(v.shape[0] + 1, *v.shape[1:]) if v.ndim else v for k, v in state_dict.items()}
    other_cfg = ModelConfig(d_model=32)
    other = DTQN(other_cfg).state_dict()
    return {
        "random bytes": rng.bytes(5000),
        "not a map": pack([1, 2, 3]),
        "wrong version": pack({**good, "v": 2}),
        "no state_dict": pack({k: v for k, v in good.items() if k != "state_dict"}),
        "no model": pack({k: v for k, v in good.items() if k != "model"}),
        "negative version": pack({**good, "version": -1}),
        "version as text": pack({**good, "version": "2"}),
        "state_dict as text": pack({**good, "state_dict": "weights"}),
        "state_dict random bytes": pack({**good, "state_dict": rng.bytes(4000)}),
        "state_dict truncated": pack({**good, "state_dict": blob[: len(blob) // 3]}),
        "state_dict empty": pack({**good, "state_dict": b""}),
        "state_dict is a tensor": pack({**good, "state_dict": torch_bytes(torch.zeros(3))}),
        "state_dict of numbers": pack({**good, "state_dict": torch_bytes({"embed.weight": 1.0})}),
        "pickle that runs code": pack({**good, "state_dict": torch_bytes(_Evil(marker))}),
        "NaN weights": pack({**good, "state_dict": torch_bytes(nan_state)}),
        "missing tensors": pack({**good, "state_dict": torch_bytes(dict(list(state_dict.items())[:3]))}),
        "wrong tensor shapes": pack({**good, "state_dict": torch_bytes(wrong_shapes)}),
        "another architecture": pack({**good, "model": model_to_dict(other_cfg), "state_dict": torch_bytes(other)}),
        "another history": pack({**good, "model": {**model, "history": 5}}),
        "unknown model field": pack({**good, "model": {**model, "layers_extra": 1}}),
        "model as a list": pack({**good, "model": [1, 2]}),
        "impossible heads": pack({**good, "model": {**model, "n_heads": 7}}),
    }


@contextlib.contextmanager
def actor_and_rogue(tmp_path: Path) -> Iterator[tuple[Actor, RogueLearner, DTQN]]:
    """An in-process Actor over a real ZenohActorLink, connected to a rogue learner; v1 applied."""
    zcfg = ZenohConfig(namespace=f"haven/fuzz-weights-{os.getpid()}", endpoint=free_tcp_endpoint())
    cfg = small_config(tmp_path, zenoh=zcfg)
    keys = Keys(zcfg.namespace)
    rogue = RogueLearner(zcfg, keys)
    model = DTQN(cfg.model)
    rogue.publish(encode_weights(1, model_to_dict(cfg.model), model.state_dict()))
    session = open_session(zcfg, "actor")
    link = ZenohActorLink(session, keys, "target-0")
    try:
        actor = Actor(cfg.actor, 0, link, "target-0")
        deadline = time.monotonic() + DEADLINE_S
        while actor.client.version != 1:
            assert time.monotonic() < deadline, "the actor never got weights v1"
            actor.client.poll()
            time.sleep(0.005)
        settle = time.monotonic() + 0.5  # the weights/latest reply and a broadcast may both bring v1
        while time.monotonic() < settle:
            actor.client.poll()
        yield actor, rogue, model
    finally:
        link.close()
        session.close()
        rogue.close()


def test_hostile_weights_are_refused_and_the_actor_acts_on_with_the_previous(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    with actor_and_rogue(tmp_path) as (actor, rogue, model):
        v1 = actor.client.model
        payloads = hostile_weights(model.cfg, model.state_dict(), marker, np.random.default_rng(7))
        for name, payload in payloads.items():
            refused = actor.client.refused
            rogue.publish(payload)
            deadline = time.monotonic() + DEADLINE_S
            while actor.client.refused == refused:
                assert actor.client.version == 1, f"{name!r} was applied"
                assert time.monotonic() < deadline, f"{name!r} never reached the actor"
                actor.client.poll()
                time.sleep(0.002)
            decisions = actor.decisions
            actor.step()
            assert actor.decisions == decisions + 1 and actor.client.model is v1, name
        assert not marker.exists(), "a weights payload ran code on the actor"
        # The queryable now serves the last hostile payload to a late joiner: refused the same way.
        refused = actor.client.refused
        assert actor.link.fetch_latest() and not actor.client.poll() and actor.client.refused == refused + 1
        good = copy.deepcopy(model)
        torch.nn.init.zeros_(good.head.weight)
        rogue.publish(encode_weights(2, model_to_dict(model.cfg), good.state_dict()))
        deadline = time.monotonic() + DEADLINE_S
        while actor.client.version != 2:
            assert time.monotonic() < deadline, "valid weights v2 were not applied after the hostile ones"
            actor.client.poll()
            time.sleep(0.002)
        assert torch.equal(actor.client.model.head.weight, good.head.weight)
        print(f"\n[figure] hostile weights: {len(payloads) + 1} payloads refused (subscription and queryable), "
              f"0 applied, the actor kept acting with v1; valid v2 applied afterwards")


@pytest.mark.timeout(8)
def test_a_first_weights_payload_describing_a_huge_network_is_refused_before_building_it(tmp_path: Path) -> None:
    zcfg = ZenohConfig(namespace=f"haven/fuzz-huge-{os.getpid()}", endpoint=free_tcp_endpoint())
    keys = Keys(zcfg.namespace)
    rogue = RogueLearner(zcfg, keys)
    session = open_session(zcfg, "actor")
    link = ZenohActorLink(session, keys, "fresh-0")
    try:
        actor = Actor(small_config(tmp_path, zenoh=zcfg).actor, 0, link, "fresh-0")
        huge = {**model_to_dict(ModelConfig()), "n_layers": 10**6, "d_model": 4, "n_heads": 1, "dim_feedforward": 1}
        rogue.publish(pack({"v": 1, "version": 1, "model": huge, "state_dict": torch_bytes({})}))
        deadline = time.monotonic() + DEADLINE_S
        while actor.client.refused == 0:  # today the poll that takes it builds 10^6 layers (~10 min)
            assert time.monotonic() < deadline, "the payload never reached the actor"
            actor.client.poll()
            time.sleep(0.002)
        assert actor.client.version == -1 and actor.client.model is None
    finally:
        link.close()
        session.close()
        rogue.close()
