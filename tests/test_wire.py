"""The wire codec v1: round trips of every message kind and rejection of malformed payloads by reason."""

from __future__ import annotations

import dataclasses
import io
import math
from typing import Any

import msgpack
import numpy as np
import pytest
import torch
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from common import wire
from common.wire import ARRAY_FIELDS, EPISODE_FIELDS, REASONS, Keys, TransitionBatch, WireError

C, F = wire.DEFAULT_C, wire.DEFAULT_F
"""The default pipeline's candidates and features per candidate (the codec's defaults)."""

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def batch_of(seed: int = 0, **kwargs: Any) -> TransitionBatch:
    return wire.synthetic_transitions(np.random.default_rng(seed), **kwargs)


def assert_batches_equal(a: TransitionBatch, b: TransitionBatch) -> None:
    for field in ("actor", "incarnation", "seq", "policy_version"):
        assert getattr(a, field) == getattr(b, field)
    for name, spec in ARRAY_FIELDS.items():
        got = getattr(b, name)
        assert got.dtype == spec.dtype, name
        np.testing.assert_array_equal(got, getattr(a, name), err_msg=name)


def raw(batch: TransitionBatch) -> dict[str, Any]:
    """The unpacked map of an encoded batch, for crafting malformed payloads."""
    return msgpack.unpackb(wire.encode_transitions(batch), raw=False)


def pack(message: dict[str, Any]) -> bytes:
    return msgpack.packb(message, use_bin_type=True)


def array_map(array: np.ndarray, dtype: str | None = None) -> dict[str, Any]:
    return {"dtype": dtype or array.dtype.str, "shape": list(array.shape), "data": array.tobytes()}


def reason_of(payload: bytes, **kwargs: Any) -> str:
    kwargs.setdefault("history", 3)
    with pytest.raises(WireError) as info:
        wire.decode_transitions(payload, **kwargs)
    return info.value.reason


# ------------------------------------------------------------------------------------------- transitions


@st.composite
def transition_batches(draw: st.DrawFn) -> tuple[TransitionBatch, int]:
    b = draw(st.integers(1, 8))
    k = draw(st.integers(1, 4))
    finite = st.floats(-1e6, 1e6, width=32, allow_nan=False, allow_infinity=False)
    base = wire.synthetic_transitions(
        np.random.default_rng(draw(st.integers(0, 2**32 - 1))),
        batch=b,
        history=k,
        actor=draw(st.from_regex(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}", fullmatch=True)),
        incarnation=draw(st.from_regex(r"[0-9a-f]{1,32}", fullmatch=True)),
        seq=draw(st.integers(0, 2**63 - 1)),
        policy_version=draw(st.integers(0, 2**63 - 1)),
    )
    # hnp.arrays fills most of a large array with one drawn value, so big batches stay within hypothesis' budget
    obs = draw(hnp.arrays(np.float32, (b, C, k, F), elements=finite))
    reward = draw(hnp.arrays(np.float32, (b,), elements=st.floats(-1e4, 1e4, width=32)))
    return dataclasses.replace(base, obs=obs, reward=reward), k


@FAST
@given(transition_batches())
def test_transitions_round_trip(case: tuple[TransitionBatch, int]) -> None:
    batch, k = case
    decoded = wire.decode_transitions(wire.encode_transitions(batch), history=k, expected_actor=batch.actor)
    assert_batches_equal(batch, decoded)
    assert decoded.size == batch.size


def test_decoded_arrays_are_read_only_views() -> None:
    decoded = wire.decode_transitions(wire.encode_transitions(batch_of()), history=3)
    assert not decoded.obs.flags.writeable
    with pytest.raises(ValueError):
        decoded.reward[0] = 1.0


def test_wire_dtype_strings_are_exact_numpy_typestrs() -> None:
    message = raw(batch_of())
    assert message["v"] == wire.PROTOCOL_VERSION == 1
    assert message["obs"]["dtype"] == "<f4"
    assert message["action"]["dtype"] == "<i8"
    assert message["obs_mask"]["dtype"] == "|u1"
    assert message["obs"]["shape"] == [64, C, 3, F]


def test_encoder_casts_compatible_dtypes_and_rejects_lossy_ones() -> None:
    batch = batch_of(batch=4)
    friendly = dataclasses.replace(
        batch,
        obs=batch.obs.astype(np.float64),
        obs_mask=batch.obs_mask.astype(bool),
        action=batch.action.tolist(),
        terminal=batch.terminal.astype(np.int32),
    )
    assert_batches_equal(batch, wire.decode_transitions(wire.encode_transitions(friendly), history=3))
    with pytest.raises(WireError) as info:
        wire.encode_transitions(dataclasses.replace(batch, action=batch.action.astype(np.float32)))
    assert info.value.reason == "dtype"
    with pytest.raises(WireError) as info:
        wire.encode_transitions(dataclasses.replace(batch, terminal=np.full(4, 300)))
    assert info.value.reason == "range"
    with pytest.raises(WireError) as info:
        wire.encode_transitions(dataclasses.replace(batch, reward=np.zeros(5, np.float32)))
    assert info.value.reason == "shape"
    with pytest.raises(WireError) as info:
        wire.encode_transitions(dataclasses.replace(batch, actor="a/b"))
    assert info.value.reason == "bad_actor_id"


@FAST
@given(st.binary(max_size=512))
def test_random_bytes_are_rejected_not_crashing(payload: bytes) -> None:
    assert reason_of(payload) in {"not_msgpack", "not_map", "version"}


def test_framing_failures() -> None:
    good = wire.encode_transitions(batch_of())
    assert reason_of(b"\xc1") == "not_msgpack"  # 0xc1 is never used by msgpack
    assert reason_of(good[: len(good) // 2]) == "not_msgpack"  # truncated
    assert reason_of(good + b"\x00") == "not_msgpack"  # trailing bytes
    assert reason_of(pack([1, 2, 3])) == "not_map"
    assert reason_of(good, max_bytes=len(good) - 1) == "oversized"
    assert reason_of(good, max_batch=63) == "oversized"
    with pytest.raises(WireError, match="bytes exceeds"):  # the default byte bound follows max_batch
        wire.decode_transitions(good, history=3, max_batch=10)
    with pytest.raises(WireError) as info:
        wire.decode_transitions("text", history=3)  # type: ignore[arg-type]
    assert info.value.reason == "type"


@pytest.mark.parametrize("version", [None, 0, 2, True, "1", 1.0])
def test_wrong_or_missing_version(version: object) -> None:
    message = raw(batch_of())
    if version is None:
        del message["v"]
    else:
        message["v"] = version
    assert reason_of(pack(message)) == "version"


def test_missing_keys_and_ignored_extras() -> None:
    message = raw(batch_of())
    message["from_the_future"] = {"anything": [1, 2]}
    assert wire.decode_transitions(pack(message), history=3).size == 64
    for key in ("actor", "incarnation", "seq", "policy_version", "next_obs", "priority"):
        broken = dict(message)
        del broken[key]
        assert reason_of(pack(broken)) == "missing_key", key
    broken = dict(message, obs={k: v for k, v in message["obs"].items() if k != "data"})
    assert reason_of(pack(broken)) == "missing_key"


@pytest.mark.parametrize(
    ("field", "dtype"),
    [("obs", "<f8"), ("obs", ">f4"), ("obs", "float32"), ("action", "<i4"), ("obs_mask", "<u1"), ("terminal", "|b1")],
)
def test_wrong_dtype_string(field: str, dtype: str) -> None:
    message = raw(batch_of())
    message[field] = dict(message[field], dtype=dtype)
    assert reason_of(pack(message)) == "dtype"


def test_wrong_shapes() -> None:
    batch = batch_of(batch=4)
    assert reason_of(wire.encode_transitions(batch), history=2) == "shape"  # k mismatch
    assert reason_of(wire.encode_transitions(batch), n_features=F - 1) == "shape"
    message = raw(batch)
    cases = {
        "short data": dict(message, obs=dict(message["obs"], data=message["obs"]["data"][:-4])),
        "inconsistent B": dict(message, reward=array_map(np.zeros(5, np.float32))),
        "shape not a list": dict(message, obs=dict(message["obs"], shape="4,9,3,16")),
        "negative dim": dict(message, action=dict(message["action"], shape=[-4])),
        "action not 1-D": dict(message, action=array_map(np.zeros((4, 1), np.int64))),
        "empty batch": {**message, **{n: array_map(np.zeros((0, *s), spec.dtype))
                                      for (n, spec), (_, s) in zip(ARRAY_FIELDS.items(), wire.item_shapes(
                                          n_candidates=C, history=3, n_features=F).values())}},
    }
    for name, broken in cases.items():
        assert reason_of(pack(broken)) == "shape", name
    assert reason_of(pack(dict(message, obs=[1, 2, 3]))) == "type"
    assert reason_of(pack(dict(message, obs=dict(message["obs"], data="text")))) == "type"


@pytest.mark.parametrize("field", ["obs", "next_obs", "reward", "discount", "priority"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_floats(field: str, bad: float) -> None:
    batch = batch_of(batch=4)
    array = np.array(getattr(batch, field))
    array.flat[1] = bad
    assert reason_of(wire.encode_transitions(dataclasses.replace(batch, **{field: array}))) == "non_finite"


def _modified(field: str, index: tuple[int, ...], value: float, batch: TransitionBatch | None = None) -> bytes:
    batch = batch or batch_of(batch=4)
    array = np.array(getattr(batch, field))
    array[index] = value
    return wire.encode_transitions(dataclasses.replace(batch, **{field: array}))


def test_value_ranges() -> None:
    assert reason_of(_modified("reward", (0,), 1e5)) == "range"  # absurd reward
    assert reason_of(_modified("reward", (0,), 50.0), max_abs_reward=10.0) == "range"
    assert reason_of(_modified("discount", (0,), 0.0)) == "range"
    assert reason_of(_modified("discount", (0,), 1.01)) == "range"
    assert reason_of(_modified("priority", (0,), 0.0)) == "range"
    assert reason_of(_modified("priority", (0,), -1.0)) == "range"
    assert reason_of(_modified("action", (0,), C)) == "range"
    assert reason_of(_modified("action", (0,), -1)) == "range"
    assert reason_of(_modified("terminal", (0,), 2)) == "range"
    assert reason_of(_modified("truncated", (0,), 7)) == "range"
    message = raw(batch_of())
    assert reason_of(pack(dict(message, seq=-1))) == "range"
    assert reason_of(pack(dict(message, policy_version=2**64 - 1))) == "range"
    assert reason_of(pack(dict(message, seq="3"))) == "type"
    assert reason_of(pack(dict(message, seq=True))) == "type"


def test_masks() -> None:
    batch = batch_of(batch=4)
    for field in ("obs_mask", "pad_mask", "next_obs_mask", "next_pad_mask"):
        assert reason_of(_modified(field, (0, 0), 2)) == "mask", field
    masked = np.array(batch.obs_mask)
    masked[0, batch.action[0]] = 0
    assert reason_of(wire.encode_transitions(dataclasses.replace(batch, obs_mask=masked))) == "mask"
    no_next = np.array(batch.next_obs_mask)
    no_next[0] = 0
    live = dataclasses.replace(batch, next_obs_mask=no_next, terminal=np.zeros(4, np.uint8))
    assert reason_of(wire.encode_transitions(live)) == "mask"
    terminal = dataclasses.replace(live, terminal=np.array([1, 0, 0, 0], np.uint8))
    assert wire.decode_transitions(wire.encode_transitions(terminal), history=3).terminal[0] == 1


BAD_IDS = ["", "a/b", "a*", "*", "**", "$x", "a$*", "a#b", "a?b", "a b", "a\tb", "x\n", "@admin", "-x", ".x",
           "a" * 65, "é", "a:b"]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_unsafe_actor_ids_are_rejected(bad: str) -> None:
    message = raw(batch_of())
    assert reason_of(pack(dict(message, actor=bad))) == "bad_actor_id"
    assert reason_of(pack(dict(message, incarnation=bad))) == "bad_actor_id"
    with pytest.raises(ValueError, match="not allowed"):
        wire.validate_actor_id(bad)


def test_actor_must_match_the_key_it_came_from() -> None:
    payload = wire.encode_transitions(batch_of(actor="actor-1"))
    assert reason_of(payload, expected_actor="actor-2") == "bad_actor_id"
    assert reason_of(pack(dict(raw(batch_of()), actor=17))) == "bad_actor_id"
    assert wire.decode_transitions(payload, history=3, expected_actor="actor-1").actor == "actor-1"


def test_schema_helpers_agree() -> None:
    shapes = wire.item_shapes(n_candidates=9, history=3, n_features=16)
    assert list(shapes) == list(ARRAY_FIELDS)
    assert shapes["obs"] == (np.dtype("<f4"), (9, 3, 16))
    assert shapes["pad_mask"] == (np.dtype("|u1"), (3,))
    assert shapes["action"] == (np.dtype("<i8"), ())
    assert [f.name for f in dataclasses.fields(TransitionBatch)][4:] == list(ARRAY_FIELDS)
    assert ARRAY_FIELDS["obs"].shape(batch=2, n_candidates=9, history=1, n_features=16) == (2, 9, 1, 16)


def test_wire_error_reasons() -> None:
    assert WireError("range", "x").reason == "range"
    assert isinstance(WireError("range", "x"), ValueError)
    with pytest.raises(ValueError):
        WireError("no_such_reason", "x")
    assert len(set(REASONS)) == len(REASONS)


# ---------------------------------------------------------------------------------------------- episodes


@st.composite
def episodes(draw: st.DrawFn) -> dict[str, Any]:
    success = draw(st.booleans())
    nonneg = st.floats(0, 1e6, allow_nan=False)
    return {
        "actor": draw(st.from_regex(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}", fullmatch=True)),
        "episode": draw(st.integers(0, 2**63 - 1)),
        "map_seed": draw(st.integers(0, 2**32)),
        "episode_seed": draw(st.integers(0, 2**32)),
        "policy": draw(st.sampled_from(["haven", "pf_fov", "vfh", "dwa", "greedy", "lstm", "lstm_mpc", "encomp"])),
        "policy_version": draw(st.integers(0, 10**9)),
        "epsilon": draw(st.floats(0, 1)),
        "success": success,
        "collision": draw(st.booleans()),
        "path_length": draw(nonneg),
        "time_to_goal": draw(nonneg) if success else None,
        "exposure": draw(nonneg),
        "min_clearance": draw(st.floats(-1, 100, allow_nan=False)),
        "return": draw(st.floats(-1e5, 1e5, allow_nan=False)),
        "steps": draw(st.integers(0, 10**6)),
        "decisions": draw(st.integers(0, 10**6)),
    }


@FAST
@given(episodes())
def test_episode_round_trip(summary: dict[str, Any]) -> None:
    assert wire.decode_episode(wire.encode_episode(summary)) == summary


def _episode() -> dict[str, Any]:
    return {
        "actor": "actor-0", "episode": 3, "map_seed": 100, "episode_seed": 7, "policy": "haven",
        "policy_version": 12, "epsilon": 0.1, "success": True, "collision": False, "path_length": 30.5,
        "time_to_goal": 41.25, "exposure": 2.5, "min_clearance": 0.4, "return": 180.0, "steps": 165,
        "decisions": 12,
    }


def _episode_reason(message: dict[str, Any]) -> str:
    with pytest.raises(WireError) as info:
        wire.decode_episode(pack({"v": 1, **message}))
    return info.value.reason


def test_episode_validation() -> None:
    good = _episode()
    assert tuple(good) == EPISODE_FIELDS
    assert wire.decode_episode(pack({"v": 1, **good, "extra": "ignored"})) == good
    failed = dict(good, success=False, time_to_goal=None)
    assert wire.decode_episode(wire.encode_episode(failed))["time_to_goal"] is None
    numpy_typed = dict(good, episode=np.int64(3), path_length=np.float32(30.5), success=np.bool_(True))
    assert wire.decode_episode(wire.encode_episode(numpy_typed)) == good
    assert _episode_reason(dict(good, time_to_goal=None)) == "range"  # success without a time
    assert _episode_reason(dict(failed, time_to_goal=12.0)) == "range"  # a time without success
    assert _episode_reason(dict(good, path_length=math.nan)) == "non_finite"
    assert _episode_reason(dict(failed, time_to_goal=math.nan)) == "non_finite"
    assert _episode_reason(dict(good, exposure=-1.0)) == "range"
    assert _episode_reason(dict(good, epsilon=1.5)) == "range"
    assert _episode_reason(dict(good, steps=-1)) == "range"
    assert _episode_reason(dict(good, success=1)) == "type"
    assert _episode_reason(dict(good, actor="x/y")) == "bad_actor_id"
    assert _episode_reason(dict(good, policy="../etc")) == "bad_actor_id"
    assert _episode_reason({k: v for k, v in good.items() if k != "return"}) == "missing_key"
    with pytest.raises(WireError) as info:
        wire.encode_episode(dict(good, sucess=True))
    assert info.value.reason == "unknown_key"
    with pytest.raises(WireError) as info:
        wire.decode_episode(pack({"v": 2, **good}))
    assert info.value.reason == "version"


# ----------------------------------------------------------------------------------------------- weights


def _model() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(16, 32), torch.nn.ReLU(), torch.nn.Linear(32, 1))


MODEL_CFG = {"n_features": 16, "history": 3, "d_model": 64, "n_layers": 2, "dropout": 0.0, "kind": "dtqn"}


@FAST
@given(st.integers(0, 2**63 - 1), st.dictionaries(st.from_regex(r"[a-z_]{1,12}", fullmatch=True),
                                                  st.one_of(st.integers(-10**6, 10**6), st.booleans(),
                                                            st.floats(allow_nan=False), st.text(max_size=8)),
                                                  max_size=6))
def test_weights_round_trip(version: int, model_cfg: dict[str, Any]) -> None:
    state = _model().state_dict()
    got_version, got_model, got_state = wire.decode_weights(wire.encode_weights(version, model_cfg, state))
    assert (got_version, got_model) == (version, model_cfg)
    assert got_state.keys() == state.keys()
    for name, tensor in state.items():
        assert torch.equal(got_state[name], tensor)


def test_weights_load_into_a_fresh_model() -> None:
    source = _model()
    target = torch.nn.Sequential(torch.nn.Linear(16, 32), torch.nn.ReLU(), torch.nn.Linear(32, 1))
    _, model_cfg, state = wire.decode_weights(wire.encode_weights(5, MODEL_CFG, source.state_dict()))
    target.load_state_dict(state)
    x = torch.randn(4, 16)
    assert torch.equal(target(x), source(x))
    assert model_cfg == MODEL_CFG


def _weights_reason(payload: bytes) -> str:
    with pytest.raises(WireError) as info:
        wire.decode_weights(payload)
    return info.value.reason


def test_corrupt_weights() -> None:
    good = wire.encode_weights(1, MODEL_CFG, _model().state_dict())
    assert _weights_reason(good[:-100]) == "not_msgpack"
    message = msgpack.unpackb(good, raw=False)
    blob = message["state_dict"]
    assert _weights_reason(pack(dict(message, state_dict=blob[: len(blob) // 2]))) == "weights"
    assert _weights_reason(pack(dict(message, state_dict=b"\x00" * 1000))) == "weights"

    class Hostile:
        def __reduce__(self) -> tuple[Any, ...]:
            return (print, ("pickle code ran",))

    buffer = io.BytesIO()
    torch.save({"w": Hostile()}, buffer)
    assert _weights_reason(pack(dict(message, state_dict=buffer.getvalue()))) == "weights"
    buffer = io.BytesIO()
    torch.save({"w": [1, 2, 3]}, buffer)  # loads with weights_only, but is not a tensor map
    assert _weights_reason(pack(dict(message, state_dict=buffer.getvalue()))) == "weights"
    poisoned = _model().state_dict()
    poisoned["0.weight"][0, 0] = math.nan
    assert _weights_reason(wire.encode_weights(2, MODEL_CFG, poisoned)) == "non_finite"
    assert _weights_reason(pack(dict(message, version=-1))) == "range"
    assert _weights_reason(pack(dict(message, model=[1]))) == "type"
    assert _weights_reason(pack({k: v for k, v in message.items() if k != "state_dict"})) == "missing_key"
    with pytest.raises(WireError) as info:
        wire.decode_weights(good, max_bytes=1000)
    assert info.value.reason == "oversized"


# ------------------------------------------------------------------------------------------------- stats


@FAST
@given(st.dictionaries(st.from_regex(r"[a-z_][a-z0-9_/]{0,20}", fullmatch=True).filter(lambda k: k != "v"),
                       st.one_of(st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=False)), max_size=20))
def test_stats_round_trip(stats: dict[str, float]) -> None:
    assert wire.decode_stats(wire.encode_stats(stats)) == stats


def test_stats_validation() -> None:
    decoded = wire.decode_stats(wire.encode_stats({"loss": math.nan, "updates": np.int64(4), "q": np.float32(1.5)}))
    assert math.isnan(decoded["loss"]) and decoded["updates"] == 4 and decoded["q"] == 1.5
    for bad in ({"loss": "high"}, {"flag": True}, {"v": 3}, {"bad key": 1}, {"": 1}):
        with pytest.raises(WireError) as info:
            wire.encode_stats(bad)
        assert info.value.reason == "type"
    with pytest.raises(WireError) as info:
        wire.decode_stats(pack({"v": 1, "loss": [1.0]}))
    assert info.value.reason == "type"
    with pytest.raises(WireError) as info:
        wire.decode_stats(pack({"v": 1, **{f"s{i}": i for i in range(300)}}))
    assert info.value.reason == "oversized"
    with pytest.raises(WireError) as info:
        wire.decode_stats(pack({"loss": 1.0}))
    assert info.value.reason == "version"


# -------------------------------------------------------------------------------------------------- keys


def test_keys_layout_and_zenoh_validity() -> None:
    keys = Keys("haven/default")
    assert keys.transitions("actor-3") == "haven/default/transitions/actor-3"
    assert keys.episodes("actor-3") == "haven/default/episodes/actor-3"
    assert keys.alive_actor("actor-3") == "haven/default/alive/actor/actor-3"
    assert keys.weights == "haven/default/weights"
    assert keys.weights_latest == "haven/default/weights/latest"
    assert keys.stats_learner == "haven/default/stats/learner"
    assert keys.alive_learner == "haven/default/alive/learner"
    pairs = [(keys.transitions_all, keys.transitions("a")), (keys.episodes_all, keys.episodes("a")),
             (keys.alive_actor_all, keys.alive_actor("a"))]
    for pattern, concrete in pairs:
        assert zenoh.KeyExpr(pattern).includes(zenoh.KeyExpr(concrete))
    assert not zenoh.KeyExpr(keys.weights).intersects(zenoh.KeyExpr(keys.weights_latest))
    assert not zenoh.KeyExpr(keys.transitions_all).intersects(zenoh.KeyExpr(Keys("haven/other").transitions("a")))


def test_actor_from_key() -> None:
    keys = Keys("runs/exp-1.2")
    for actor in ("a", "actor-0", "A_b.c", "x" * 64):
        for key in (keys.transitions(actor), keys.episodes(actor), keys.alive_actor(actor)):
            assert keys.actor_from_key(key) == actor
            assert keys.actor_from_key(zenoh.KeyExpr(key)) == actor
    for bad in ("runs/exp-1.2/weights", "runs/exp-1.2/transitions/a/b", "other/transitions/a",
                "runs/exp-1.2/transitions/", "runs/exp-1.2/transitions/*", "runs/exp-1.2x/transitions/a"):
        with pytest.raises(ValueError):
            keys.actor_from_key(bad)


@pytest.mark.parametrize("namespace", ["", "/haven", "haven/", "haven//x", "haven/*", "haven/**", "ha ven", "a$*",
                                       "@/x", "a#", "x" * 201, 5])
def test_bad_namespaces(namespace: Any) -> None:
    with pytest.raises(ValueError, match="namespace"):
        Keys(namespace)


@pytest.mark.parametrize("bad", ["a/b", "*", "", "a b"])
def test_keys_reject_unsafe_actor_ids(bad: str) -> None:
    keys = Keys("haven/default")
    for method in (keys.transitions, keys.episodes, keys.alive_actor):
        with pytest.raises(ValueError, match="actor id"):
            method(bad)
