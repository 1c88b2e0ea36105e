"""Wire protocol v1 (SPEC section 4): msgpack codecs, validation and key expressions.

Every payload is a msgpack map carrying ``"v": 1``; unknown extra fields are ignored so a newer sender can
add fields without breaking an older receiver. Decoders never trust the sender: a payload that fails a
check raises :class:`WireError`, whose ``reason`` (one of :data:`REASONS`) lets a receiver count drops per
cause instead of crashing. Nothing here imports zenoh, so the codec also serves the in-process (serial)
mode and the MCAP log.

ndarrays travel as ``{"dtype": <typestr>, "shape": [...], "data": <bin>}``, little-endian, with the
typestr exactly numpy's ``dtype.str`` of the field's schema dtype (``"<f4"``, ``"<i8"``, ``"|u1"``).
Decoded arrays are **read-only views** onto the received bytes (zero copy); call ``.copy()`` to modify
them. No decoder uses pickle: weights are loaded with ``torch.load(..., weights_only=True)``.

Episode summaries: ``time_to_goal`` is ``None`` (msgpack nil) exactly when ``success`` is false, and a
finite number of seconds >= 0 when it is true; every other float must be finite.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import math
import re
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np

from common.config import CandidateConfig, ModelConfig
from common.files import verify_zip

#: The default pipeline's sizes (SPEC section 7); the learner passes its own.
DEFAULT_C, DEFAULT_F = CandidateConfig().max_candidates, ModelConfig().n_features

PROTOCOL_VERSION = 1

REASONS: tuple[str, ...] = (
    "oversized",  # payload or batch larger than the receiver's bound
    "not_msgpack",  # bytes that do not unpack
    "not_map",  # valid msgpack whose top level is not a map
    "version",  # "v" missing or not PROTOCOL_VERSION
    "missing_key",  # a required field is absent
    "unknown_key",  # an encoder was handed a field the schema does not know
    "type",  # a field of the wrong msgpack type
    "dtype",  # an ndarray with a dtype string other than the schema's
    "shape",  # an ndarray whose shape disagrees with the schema or its data length
    "non_finite",  # NaN or infinity where the schema needs a finite number
    "range",  # a number outside its allowed range (action, reward, discount, priority, flags, ...)
    "mask",  # a mask that is not 0/1, a chosen candidate that is masked, no valid next candidate
    "bad_actor_id",  # an actor id / incarnation / name unsafe for a key expression, or not the sender's
    "weights",  # a state_dict that torch cannot load (truncated, corrupt, not tensors)
)
"""Every value :attr:`WireError.reason` can take, so receivers can create their drop counters up front."""


class WireError(ValueError):
    """A payload (or a value handed to an encoder) that breaks the wire protocol.

    ``reason`` is a short machine-readable tag from :data:`REASONS`; the message says what exactly failed.
    """

    def __init__(self, reason: str, message: str) -> None:
        if reason not in REASONS:
            raise ValueError(f"unknown WireError reason {reason!r}")
        super().__init__(f"{reason}: {message}")
        self.reason = reason


# --------------------------------------------------------------------------------------------- identifiers

_ID_RE = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}")
"""One key-expression chunk that is safe verbatim: no '/', wildcards ('*', '$'), '#', '?', '@', spaces."""

_STAT_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_.\-/]{0,63}")
_NAMESPACE_MAX = 200


def validate_actor_id(actor_id: object, what: str = "actor id") -> str:
    """Return ``actor_id`` if it is a safe key-expression chunk (1-64 of ``[A-Za-z0-9_.-]``), else raise.

    Raises ValueError with a message naming ``what`` and the offending value.
    """
    if not isinstance(actor_id, str) or not _ID_RE.fullmatch(actor_id):
        raise ValueError(
            f"{what} {actor_id!r} is not allowed: use 1 to 64 characters from [A-Za-z0-9_.-], "
            "not starting with '.' or '-' (no '/', '*', '$', '#', '?', '@' or whitespace)"
        )
    return actor_id


def validate_namespace(namespace: object) -> str:
    """Return ``namespace`` if it is one or more '/'-separated safe chunks (e.g. ``haven/default``)."""
    if not isinstance(namespace, str) or not namespace or len(namespace) > _NAMESPACE_MAX:
        raise ValueError(f"namespace {namespace!r} must be a non-empty string of at most {_NAMESPACE_MAX} chars")
    for chunk in namespace.split("/"):
        if not _ID_RE.fullmatch(chunk):
            raise ValueError(
                f"namespace {namespace!r}: chunk {chunk!r} is not allowed; chunks are 1 to 64 characters "
                "from [A-Za-z0-9_.-] separated by single '/' (no wildcards, '#', '?', '@', spaces, "
                "leading or trailing '/')"
            )
    return namespace


def check_id(value: object, field: str) -> str:
    """``value`` if it is a safe actor id (see :func:`validate_actor_id`), else WireError("bad_actor_id")."""
    try:
        return validate_actor_id(value, field)
    except ValueError as exc:
        raise WireError("bad_actor_id", str(exc)) from None


class Keys:
    """The key expressions of one run, all under ``namespace`` (SPEC section 4 table)."""

    def __init__(self, namespace: str) -> None:
        self.namespace = validate_namespace(namespace)
        ns = self.namespace
        self.transitions_all = f"{ns}/transitions/*"
        self.episodes_all = f"{ns}/episodes/*"
        # A subscriber on `weights` does not match `weights/latest` (and must not: that is the queryable).
        self.weights = f"{ns}/weights"
        self.weights_latest = f"{ns}/weights/latest"
        self.stats_learner = f"{ns}/stats/learner"
        self.alive_learner = f"{ns}/alive/learner"
        self.alive_actor_all = f"{ns}/alive/actor/*"
        self._actor_key_re = re.compile(
            re.escape(ns) + r"/(?:transitions|episodes|alive/actor)/(" + _ID_RE.pattern + r")"
        )

    def transitions(self, actor_id: str) -> str:
        """Where actor ``actor_id`` publishes its transition batches."""
        return f"{self.namespace}/transitions/{validate_actor_id(actor_id)}"

    def episodes(self, actor_id: str) -> str:
        """Where actor ``actor_id`` publishes its episode summaries."""
        return f"{self.namespace}/episodes/{validate_actor_id(actor_id)}"

    def alive_actor(self, actor_id: str) -> str:
        """The liveliness token of actor ``actor_id``."""
        return f"{self.namespace}/alive/actor/{validate_actor_id(actor_id)}"

    def actor_from_key(self, key: object) -> str:
        """The actor id in a transitions, episodes or alive/actor key of this namespace (str or KeyExpr).

        Raises ValueError for any other key.
        """
        text = str(key)
        match = self._actor_key_re.fullmatch(text)
        if match is None:
            raise ValueError(f"key {text!r} is not a per-actor key under namespace {self.namespace!r}")
        return match.group(1)

    def __repr__(self) -> str:
        return f"Keys({self.namespace!r})"


# --------------------------------------------------------------------------------------- msgpack framing


def _pack(message: dict[str, Any]) -> bytes:
    return msgpack.packb({"v": PROTOCOL_VERSION, **message}, use_bin_type=True)


def _unpack(payload: bytes | bytearray | memoryview, max_bytes: int) -> dict[str, Any]:
    """Bytes -> the top-level map, after the size, msgpack and version checks."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("type", f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise WireError("oversized", f"payload of {len(payload)} bytes exceeds {max_bytes}")
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types (ExtraData, FormatError, StackError, ...)
        raise WireError("not_msgpack", f"{type(exc).__name__}: {exc}") from None
    if not isinstance(message, dict):
        raise WireError("not_map", f"top level is {type(message).__name__}, not a map")
    version = message.get("v")
    if type(version) is not int or version != PROTOCOL_VERSION:
        raise WireError("version", f"expected v = {PROTOCOL_VERSION}, got {version!r}")
    return message


def _require(message: Mapping[str, Any], key: str) -> Any:
    try:
        return message[key]
    except KeyError:
        raise WireError("missing_key", f"field {key!r} is missing") from None


def _uint(value: object, field: str) -> int:
    """A non-negative int that fits int64 (bools are not ints here)."""
    if type(value) is not int:
        if isinstance(value, np.integer):
            value = int(value)
        else:
            raise WireError("type", f"{field} must be an integer, got {type(value).__name__}")
    if not 0 <= value < 2**63:
        raise WireError("range", f"{field} must be in [0, 2^63), got {value}")
    return value


def _finite_float(value: object, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise WireError("type", f"{field} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise WireError("non_finite", f"{field} must be finite, got {value}")
    return value


# ------------------------------------------------------------------------------------------------ ndarrays


@dataclasses.dataclass(frozen=True)
class ArraySpec:
    """Schema of one array field: its dtype and its dimensions named by symbol.

    Symbols: ``B`` batch, ``C`` candidates, ``k`` history length, ``F`` features per candidate.
    """

    dtype: np.dtype
    dims: tuple[str, ...]
    description: str = ""
    """What one row holds (the MCAP log's schema shows it; there ``obs[c].history[j].features`` is the
    feature vector of candidate c at history step j)."""

    @property
    def wire_dtype(self) -> str:
        """The exact dtype string on the wire (numpy's typestr, e.g. ``"<f4"``, ``"|u1"``)."""
        return self.dtype.str

    def shape(self, *, batch: int, n_candidates: int, history: int, n_features: int) -> tuple[int, ...]:
        """The concrete shape for the given sizes."""
        sizes = {"B": batch, "C": n_candidates, "k": history, "F": n_features}
        return tuple(sizes[d] for d in self.dims)


_F4, _I8, _U1 = np.dtype("<f4"), np.dtype("<i8"), np.dtype("|u1")

ARRAY_FIELDS: dict[str, ArraySpec] = {
    "obs": ArraySpec(_F4, ("B", "C", "k", "F"), "(C, k, 16) float32: obs[c].history[j].features of candidate c"),
    "obs_mask": ArraySpec(_U1, ("B", "C"), "(C,) uint8: validity mask of the candidates (SPEC 2)"),
    "pad_mask": ArraySpec(_U1, ("B", "k"), "(k,) uint8: padding mask of the history steps (SPEC 2)"),
    "action": ArraySpec(_I8, ("B",), "int64: index of the chosen candidate"),
    "reward": ArraySpec(_F4, ("B",), "float32: SMDP return over the decision"),
    "discount": ArraySpec(_F4, ("B",), "float32: gamma^tau"),
    "next_obs": ArraySpec(_F4, ("B", "C", "k", "F"), "(C, k, 16) float32: features at the next decision"),
    "next_obs_mask": ArraySpec(_U1, ("B", "C"), "(C,) uint8: candidate validity at the next decision"),
    "next_pad_mask": ArraySpec(_U1, ("B", "k"), "(k,) uint8: history padding at the next decision"),
    "terminal": ArraySpec(_U1, ("B",), "uint8: 1 if the episode ended in a terminal state"),
    "truncated": ArraySpec(_U1, ("B",), "uint8: 1 if the episode was cut by the step cap"),
    "priority": ArraySpec(_F4, ("B",), "float32: initial replay priority from the actor"),
}
"""The transition arrays, in wire order: name -> dtype and dimension symbols (shared by replay and log)."""


def item_shapes(*, n_candidates: int, history: int, n_features: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Per-transition (batch axis removed) dtype and shape of every array field, e.g. to allocate replay."""
    return {
        name: (spec.dtype, spec.shape(batch=1, n_candidates=n_candidates, history=history, n_features=n_features)[1:])
        for name, spec in ARRAY_FIELDS.items()
    }


def _encode_array(array: np.ndarray, spec: ArraySpec, name: str) -> dict[str, Any]:
    """Cast to the schema dtype: any real number to a float field, ints/bools to an int field if they fit."""
    kinds = "biuf" if spec.dtype.kind == "f" else "biu"
    if array.dtype.kind not in kinds:
        raise WireError("dtype", f"{name} of dtype {array.dtype} cannot be sent as {spec.dtype}")
    data = np.ascontiguousarray(array, dtype=spec.dtype)
    if spec.dtype.kind != "f" and array.dtype.kind != "b" and not np.array_equal(data, array):
        raise WireError("range", f"{name} has values that do not fit {spec.dtype}")
    return {"dtype": spec.wire_dtype, "shape": list(data.shape), "data": memoryview(data).cast("B")}


def _decode_array(obj: object, name: str, spec: ArraySpec, expected: tuple[int, ...]) -> np.ndarray:
    if not isinstance(obj, dict):
        raise WireError("type", f"{name} must be an ndarray map, got {type(obj).__name__}")
    missing = [f for f in ("dtype", "shape", "data") if f not in obj]
    if missing:
        raise WireError("missing_key", f"{name} lacks {missing}")
    dtype, shape, data = obj["dtype"], obj["shape"], obj["data"]
    if dtype != spec.wire_dtype:
        raise WireError("dtype", f"{name} has dtype {dtype!r}, expected {spec.wire_dtype!r}")
    if not isinstance(shape, list) or not all(type(d) is int and d >= 0 for d in shape):
        raise WireError("shape", f"{name} shape must be a list of non-negative ints, got {shape!r}")
    if tuple(shape) != expected:
        raise WireError("shape", f"{name} has shape {tuple(shape)}, expected {expected}")
    if not isinstance(data, bytes):
        raise WireError("type", f"{name} data must be bin, got {type(data).__name__}")
    if len(data) != math.prod(shape) * spec.dtype.itemsize:
        raise WireError("shape", f"{name} carries {len(data)} bytes, shape {tuple(shape)} needs "
                        f"{math.prod(shape) * spec.dtype.itemsize}")
    return np.frombuffer(data, dtype=spec.dtype).reshape(shape)


# --------------------------------------------------------------------------------------------- transitions


@dataclasses.dataclass
class TransitionBatch:
    """A batch of B SMDP transitions from one actor (arrays stacked on axis 0; schema in ARRAY_FIELDS).

    ``obs``/``next_obs`` are (B, C, k, F) float32 raw features, ``*_mask`` are 0/1 uint8, ``action`` the
    chosen candidate index, ``discount`` gamma^tau, ``priority`` the actor's initial priority.
    """

    actor: str
    incarnation: str
    seq: int
    policy_version: int
    obs: np.ndarray
    obs_mask: np.ndarray
    pad_mask: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    discount: np.ndarray
    next_obs: np.ndarray
    next_obs_mask: np.ndarray
    next_pad_mask: np.ndarray
    terminal: np.ndarray
    truncated: np.ndarray
    priority: np.ndarray

    @property
    def size(self) -> int:
        """B, the number of transitions."""
        return int(np.shape(self.action)[0])


TRANSITION_HEADER: dict[str, type] = {"actor": str, "incarnation": str, "seq": int, "policy_version": int}
"""The per-batch scalars of a TransitionBatch (its fields besides ARRAY_FIELDS), in wire order, and their types."""

DEFAULT_MAX_ABS_REWARD = 1.0e4
"""Larger SMDP returns are absurd for the SPEC's reward scale (|R| stays below a few hundred) and dropped."""


def encode_transitions(batch: TransitionBatch) -> bytes:
    """Pack a batch (arrays cast to the schema dtypes, shapes checked for consistency) into a v1 payload.

    C, k and F are taken from ``obs``; float fields accept any real dtype (float64 is rounded to float32),
    integer and mask fields accept bool or integer arrays whose values fit.

    Raises WireError for an unsafe actor id or incarnation, a bad seq/version or inconsistent shapes;
    the content checks (finite, ranges, masks) are the decoder's, see :func:`validate_transitions`.
    """
    message: dict[str, Any] = {
        "actor": check_id(batch.actor, "actor"),
        "incarnation": check_id(batch.incarnation, "incarnation"),
        "seq": _uint(batch.seq, "seq"),
        "policy_version": _uint(batch.policy_version, "policy_version"),
    }
    obs = np.asarray(batch.obs)
    if obs.ndim != 4:
        raise WireError("shape", f"obs must be (B, C, k, F), got shape {obs.shape}")
    b, c, k, f = obs.shape
    for name, spec in ARRAY_FIELDS.items():
        array = np.asarray(getattr(batch, name))
        expected = spec.shape(batch=b, n_candidates=c, history=k, n_features=f)
        if array.shape != expected:
            raise WireError("shape", f"{name} has shape {array.shape}, expected {expected}")
        message[name] = _encode_array(array, spec, name)
    return _pack(message)


@functools.lru_cache(maxsize=16)
def _default_max_bytes(max_batch: int, n_candidates: int, history: int, n_features: int) -> int:
    shapes = item_shapes(n_candidates=n_candidates, history=history, n_features=n_features)
    return max_batch * sum(dtype.itemsize * math.prod(shape) for dtype, shape in shapes.values()) + 65536


def decode_transitions(
    payload: bytes | bytearray | memoryview,
    *,
    history: int,
    n_candidates: int = DEFAULT_C,
    n_features: int = DEFAULT_F,
    max_batch: int = 4096,
    max_bytes: int | None = None,
    max_abs_reward: float = DEFAULT_MAX_ABS_REWARD,
    expected_actor: str | None = None,
) -> TransitionBatch:
    """Unpack and fully validate a transitions payload; arrays are read-only views (see module doc).

    ``max_bytes`` defaults to the exact size of a ``max_batch`` batch plus 64 KiB of framing slack.
    ``expected_actor``, when given (e.g. the id parsed from the sample's key), must equal the ``actor``
    field, so one actor cannot publish under another's name. Raises WireError on any failure.
    """
    if max_bytes is None:
        max_bytes = _default_max_bytes(max_batch, n_candidates, history, n_features)
    message = _unpack(payload, max_bytes)
    actor = check_id(_require(message, "actor"), "actor")
    if expected_actor is not None and actor != expected_actor:
        raise WireError("bad_actor_id", f"batch claims actor {actor!r} but arrived from {expected_actor!r}")
    header = {
        "actor": actor,
        "incarnation": check_id(_require(message, "incarnation"), "incarnation"),
        "seq": _uint(_require(message, "seq"), "seq"),
        "policy_version": _uint(_require(message, "policy_version"), "policy_version"),
    }
    action_obj = _require(message, "action")
    shape = action_obj.get("shape") if isinstance(action_obj, dict) else None
    if not (isinstance(shape, list) and len(shape) == 1 and type(shape[0]) is int):
        raise WireError("shape", f"action shape must be [B], got {shape!r}")
    b = shape[0]
    if b > max_batch:
        raise WireError("oversized", f"batch of {b} transitions exceeds {max_batch}")
    arrays = {
        name: _decode_array(
            _require(message, name),
            name,
            spec,
            spec.shape(batch=b, n_candidates=n_candidates, history=history, n_features=n_features),
        )
        for name, spec in ARRAY_FIELDS.items()
    }
    batch = TransitionBatch(**header, **arrays)
    validate_transitions(batch, max_abs_reward=max_abs_reward)
    return batch


def validate_transitions(batch: TransitionBatch, *, max_abs_reward: float = DEFAULT_MAX_ABS_REWARD) -> None:
    """Check a shape-consistent batch's content; raise WireError naming the first failed rule.

    Rules: B >= 1; obs, next_obs, reward, discount, priority finite; masks and flags only 0/1; action in
    [0, C) and obs_mask[b, action] == 1; discount in (0, 1]; |reward| <= max_abs_reward; priority > 0;
    at least one valid next candidate unless terminal. Used by the decoder and by in-process transport.
    """
    b, c = batch.obs_mask.shape
    if b < 1:
        raise WireError("shape", "empty batch")
    for name in ("obs", "next_obs", "reward", "discount", "priority"):
        if not np.isfinite(getattr(batch, name)).all():
            raise WireError("non_finite", f"{name} contains NaN or infinity")
    for name in ("obs_mask", "pad_mask", "next_obs_mask", "next_pad_mask"):
        if (getattr(batch, name) > 1).any():
            raise WireError("mask", f"{name} has values other than 0 and 1")
    for name in ("terminal", "truncated"):
        if (getattr(batch, name) > 1).any():
            raise WireError("range", f"{name} has values other than 0 and 1")
    action = batch.action
    if ((action < 0) | (action >= c)).any():
        raise WireError("range", f"action outside [0, {c}): {action[(action < 0) | (action >= c)][:4].tolist()}")
    if not batch.obs_mask[np.arange(b), action].all():
        raise WireError("mask", "an action picks a masked-out candidate")
    if not ((batch.discount > 0) & (batch.discount <= 1)).all():
        raise WireError("range", "discount outside (0, 1]")
    if (np.abs(batch.reward) > max_abs_reward).any():
        raise WireError("range", f"|reward| exceeds {max_abs_reward}")
    if not (batch.priority > 0).all():
        raise WireError("range", "priority must be > 0")
    if not (batch.next_obs_mask.any(axis=1) | (batch.terminal == 1)).all():
        raise WireError("mask", "a non-terminal transition has no valid next candidate")


def synthetic_transitions(
    rng: np.random.Generator,
    *,
    batch: int = 64,
    history: int = 3,
    n_candidates: int = DEFAULT_C,
    n_features: int = DEFAULT_F,
    actor: str = "actor-0",
    incarnation: str = "0000",
    seq: int = 0,
    policy_version: int = 0,
) -> TransitionBatch:
    """A random batch that passes :func:`validate_transitions`, for tests and benchmarks."""
    b, c, k, f = batch, n_candidates, history, n_features

    def masks() -> tuple[np.ndarray, np.ndarray]:
        mask = (rng.random((b, c)) < 0.6).astype(np.uint8)
        mask[np.arange(b), rng.integers(0, c, b)] = 1  # at least one valid candidate per row
        pad = (rng.random((b, k)) < 0.2).astype(np.uint8)
        return mask, pad

    obs_mask, pad_mask = masks()
    next_obs_mask, next_pad_mask = masks()
    action = np.array([rng.choice(np.flatnonzero(row)) for row in obs_mask], dtype=np.int64)
    tau = rng.integers(1, 21, b)
    return TransitionBatch(
        actor=actor,
        incarnation=incarnation,
        seq=seq,
        policy_version=policy_version,
        obs=rng.standard_normal((b, c, k, f), dtype=np.float32),
        obs_mask=obs_mask,
        pad_mask=pad_mask,
        action=action,
        reward=rng.uniform(-50, 50, b).astype(np.float32),
        discount=(0.99**tau).astype(np.float32),
        next_obs=rng.standard_normal((b, c, k, f), dtype=np.float32),
        next_obs_mask=next_obs_mask,
        next_pad_mask=next_pad_mask,
        terminal=(rng.random(b) < 0.05).astype(np.uint8),
        truncated=(rng.random(b) < 0.02).astype(np.uint8),
        priority=rng.uniform(0.01, 10.0, b).astype(np.float32),
    )


# ------------------------------------------------------------------------------------------------ episodes

_EPISODE_FIELDS: dict[str, str] = {
    "actor": "id",
    "episode": "uint",
    "map_seed": "uint",
    "episode_seed": "uint",
    "policy": "id",
    "policy_version": "uint",
    "epsilon": "probability",
    "success": "bool",
    "collision": "bool",
    "path_length": "nonneg",
    "time_to_goal": "time_to_goal",
    "exposure": "nonneg",
    "min_clearance": "float",
    "return": "float",
    "steps": "uint",
    "decisions": "uint",
}
"""Episode summary fields (SPEC table) -> validation kind."""

EPISODE_FIELDS: tuple[str, ...] = tuple(_EPISODE_FIELDS)
"""The fields of an episode summary, in SPEC order."""

_KIND_TYPES = {"id": str, "uint": int, "bool": bool, "probability": float, "nonneg": float, "float": float,
               "time_to_goal": float}  # fmt: skip
EPISODE_TYPES: dict[str, type] = {field: _KIND_TYPES[kind] for field, kind in _EPISODE_FIELDS.items()}
"""The Python type of each episode summary field, in SPEC order."""
EPISODE_OPTIONAL: tuple[str, ...] = tuple(field for field, kind in _EPISODE_FIELDS.items() if kind == "time_to_goal")
"""The fields that are None exactly when the episode failed (``time_to_goal``)."""


def _episode_value(kind: str, value: object, field: str) -> Any:
    if kind == "id":
        return check_id(value, field)
    if kind == "uint":
        return _uint(value, field)
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise WireError("type", f"{field} must be a bool, got {type(value).__name__}")
        return bool(value)
    number = _finite_float(value, field)
    if kind in ("nonneg", "time_to_goal") and number < 0:
        raise WireError("range", f"{field} must be >= 0, got {number}")
    if kind == "probability" and not 0 <= number <= 1:
        raise WireError("range", f"{field} must be in [0, 1], got {number}")
    return number


def _validate_episode(summary: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for field, kind in _EPISODE_FIELDS.items():
        value = _require(summary, field)
        out[field] = None if kind == "time_to_goal" and value is None else _episode_value(kind, value, field)
    if out["success"] != (out["time_to_goal"] is not None):
        raise WireError(
            "range", f"time_to_goal must be a number iff success; got success={out['success']}, "
            f"time_to_goal={out['time_to_goal']!r}"
        )
    return out


def encode_episode(summary: Mapping[str, Any]) -> bytes:
    """Pack one finished episode's summary (exactly the EPISODE_FIELDS; numpy scalars accepted)."""
    unknown = set(summary) - set(_EPISODE_FIELDS)
    if unknown:
        raise WireError("unknown_key", f"episode summary has fields outside the schema: {sorted(unknown)}")
    return _pack(_validate_episode(summary))


def decode_episode(payload: bytes | bytearray | memoryview, *, max_bytes: int = 1 << 16) -> dict[str, Any]:
    """Unpack and validate an episode summary; returns exactly the EPISODE_FIELDS (extras dropped)."""
    return _validate_episode(_unpack(payload, max_bytes))


# ------------------------------------------------------------------------------------------------- weights


def _check_model(model: object) -> dict[str, Any]:
    """The model hyperparameters: a flat map str -> scalar (or list of scalars)."""
    if not isinstance(model, dict):
        raise WireError("type", f"model must be a map, got {type(model).__name__}")
    scalar = (bool, int, float, str)
    for key, value in model.items():
        if not isinstance(key, str):
            raise WireError("type", f"model key {key!r} is not a string")
        is_list = isinstance(value, (list, tuple)) and all(isinstance(v, scalar) for v in value)
        if not (isinstance(value, scalar) or is_list):
            raise WireError("type", f"model[{key!r}] must be a scalar or a list of scalars, got {value!r}")
    return {k: list(v) if isinstance(v, tuple) else v for k, v in model.items()}


def encode_weights(version: int, model: Mapping[str, Any], state_dict: Mapping[str, Any]) -> bytes:
    """Pack a weights broadcast: ``version``, the model hyperparameters and ``torch.save(state_dict)``.

    Tensors are detached and moved to the CPU first, so any receiver can load them.
    """
    import torch  # here, not at module level: transitions, episodes and stats users need no torch import

    message = {"version": _uint(version, "version"), "model": _check_model(dict(model))}
    buffer = io.BytesIO()
    torch.save({name: tensor.detach().cpu() for name, tensor in state_dict.items()}, buffer)
    return _pack({**message, "state_dict": buffer.getvalue()})


def decode_weights(
    payload: bytes | bytearray | memoryview, *, max_bytes: int = 256 << 20
) -> tuple[int, dict[str, Any], dict[str, Any]]:
    """Unpack a weights payload into ``(version, model, state_dict)``.

    The state_dict is loaded on the CPU with ``torch.load(..., weights_only=True)``; anything that does
    not load into a map str -> Tensor raises WireError("weights"), and NaN/inf in a floating tensor
    raises WireError("non_finite") so a diverged learner cannot poison its actors.
    """
    import torch  # lazily, as in encode_weights

    message = _unpack(payload, max_bytes)
    version = _uint(_require(message, "version"), "version")
    model = _check_model(_require(message, "model"))
    blob = _require(message, "state_dict")
    if not isinstance(blob, bytes):
        raise WireError("type", f"state_dict must be bin, got {type(blob).__name__}")
    try:
        verify_zip(io.BytesIO(blob))
        state_dict = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated or hostile files
        raise WireError("weights", f"state_dict does not load: {type(exc).__name__}: {exc}") from None
    if not isinstance(state_dict, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state_dict.items()
    ):
        raise WireError("weights", "state_dict is not a map of str -> Tensor")
    for name, tensor in state_dict.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise WireError("non_finite", f"state_dict[{name!r}] contains NaN or infinity")
    return version, model, state_dict


# --------------------------------------------------------------------------------------------------- stats

_MAX_STATS = 256


def _validate_stats(stats: Mapping[Any, Any], *, skip_version: bool) -> dict[str, int | float]:
    out: dict[str, int | float] = {}
    for key, value in stats.items():
        if skip_version and key == "v":
            continue
        if not isinstance(key, str) or not _STAT_KEY_RE.fullmatch(key) or key == "v":
            raise WireError("type", f"stat name {key!r} must match {_STAT_KEY_RE.pattern} and not be 'v'")
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise WireError("type", f"stat {key!r} must be a number, got {type(value).__name__}")
        out[key] = value.item() if isinstance(value, np.generic) else value
    if len(out) > _MAX_STATS:
        raise WireError("oversized", f"{len(out)} stats exceed {_MAX_STATS}")
    return out


def encode_stats(stats: Mapping[str, int | float]) -> bytes:
    """Pack the learner's periodic counters: a flat map name -> number.

    NaN and infinity are allowed: a diverged loss must stay visible on dashboards rather than be dropped.
    """
    return _pack(_validate_stats(stats, skip_version=False))


def decode_stats(payload: bytes | bytearray | memoryview, *, max_bytes: int = 1 << 16) -> dict[str, int | float]:
    """Unpack the learner's counters into a flat dict name -> number (without ``v``)."""
    return _validate_stats(_unpack(payload, max_bytes), skip_version=True)
