"""The log's format: its topics, the JSON Schema of each channel, and the JSON encoding of each message.

Every schema is derived from the wire protocol's (``common.wire``): the transition arrays and their dtypes
from ``ARRAY_FIELDS``, the per-batch scalars from ``TRANSITION_HEADER``, the episode fields and types from
``EPISODE_TYPES`` (``tests/test_log.py`` pins them together). What the log adds is how a row nests as
JSON: multi-dimensional rows become lists of named objects because Foxglove's JSON Schema parser accepts no
arrays of arrays (``obs[c].history[j].features``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from mcap.writer import LIBRARY_IDENTIFIER

from common.wire import ARRAY_FIELDS, EPISODE_OPTIONAL, EPISODE_TYPES, TRANSITION_HEADER

TOPIC_TRANSITIONS = "/transitions"
TOPIC_EPISODES = "/episodes"
TOPIC_STATS = "/stats"
LOG_FORMAT_VERSION = "1"
LIBRARY = f"haven learner.log v{LOG_FORMAT_VERSION}; {LIBRARY_IDENTIFIER}"
CHANNEL_METADATA = {"haven_log_version": LOG_FORMAT_VERSION}
_JSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


class LogError(Exception):
    """A log that cannot be read (missing, not MCAP) or a recorder whose writer thread failed."""


@dataclasses.dataclass(frozen=True)
class ArrayField:
    """One array of a transition batch: dtype, and the shape of one row as nested JSON."""

    dtype: np.dtype
    row_ndim: int
    """Dimensions of one row (the batch axis removed)."""
    levels: tuple[str, ...]
    """Object keys that nest the inner dimensions (length ``row_ndim - 1``; empty for 0-D and 1-D rows)."""
    description: str


_LEVELS = {"k": "history", "F": "features"}
"""The object key that nests each inner dimension of a row (the wire's dimension symbols)."""
TRANSITION_FIELDS: dict[str, ArrayField] = {
    name: ArrayField(spec.dtype, len(spec.dims) - 1, tuple(_LEVELS[d] for d in spec.dims[2:]), spec.description)
    for name, spec in ARRAY_FIELDS.items()
}
"""The wire's transition arrays as the log writes them, one row per message."""
TRANSITION_METADATA: dict[str, type] = dict(TRANSITION_HEADER)
"""Per-batch scalars of a transition batch, repeated in every row's message."""

EPISODE_FIELDS: dict[str, type] = dict(EPISODE_TYPES)
"""Keys an episode summary must have (SPEC section 4, the wire's) and the type each is written as; extra
scalar keys are kept."""
(_UNDEFINED_UNLESS_SUCCESS,) = EPISODE_OPTIONAL
"""The episode field without a value (None or NaN) unless the episode succeeded; then left out of the message."""

_JSON_TYPES = {str: "string", int: "integer", float: "number", bool: "boolean"}


# ---------------------------------------------------------------------------------------------------------
# Schemas

def _schema_document(title: str, description: str, properties: dict[str, Any],
                     required: list[str] | None = None) -> bytes:
    """A JSON Schema object document; every property is required unless ``required`` lists fewer."""
    return orjson.dumps({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties) if required is None else required,
    })


def _row_schema(field: ArrayField) -> dict[str, Any]:
    leaf = {"type": "number" if field.dtype.kind == "f" else "integer"}
    if field.row_ndim == 0:
        return {**leaf, "description": field.description}
    schema: dict[str, Any] = {"type": "array", "items": leaf}
    for name in reversed(field.levels):
        schema = {"type": "array", "items": {"type": "object", "properties": {name: schema}, "required": [name]}}
    return {**schema, "description": field.description}


@functools.cache
def transition_schema() -> bytes:
    """JSON Schema of one ``/transitions`` message."""
    properties: dict[str, Any] = {name: {"type": _JSON_TYPES[tp]} for name, tp in TRANSITION_METADATA.items()}
    properties["batch_row"] = {"type": "integer", "description": "row of this transition in its batch"}
    properties["batch_size"] = {"type": "integer", "description": "rows of the batch it arrived in"}
    properties.update({name: _row_schema(field) for name, field in TRANSITION_FIELDS.items()})
    return _schema_document("haven.Transition", "One SMDP transition as the learner accepted it (SPEC 4).",
                            properties)


@functools.cache
def episode_schema() -> bytes:
    """JSON Schema of one ``/episodes`` message."""
    properties: dict[str, Any] = {name: {"type": _JSON_TYPES[tp]} for name, tp in EPISODE_FIELDS.items()}
    properties[_UNDEFINED_UNLESS_SUCCESS]["description"] = "s; absent when the episode did not reach the goal"
    required = [name for name in properties if name != _UNDEFINED_UNLESS_SUCCESS]
    return _schema_document("haven.Episode", "One finished episode (SPEC 4 and 5).", properties, required)


def _stats_schema(fields: Mapping[str, str]) -> bytes:
    # Nothing required: a stat without a value yet (the loss before the first update) is left out.
    return _schema_document("haven.LearnerStats", "Periodic learner scalars.",
                            {name: {"type": tp} for name, tp in fields.items()}, [])


# ---------------------------------------------------------------------------------------------------------
# Validation and encoding

@dataclasses.dataclass(frozen=True)
class _Batch:
    arrays: dict[str, np.ndarray]
    metadata: dict[str, Any]

    @property
    def size(self) -> int:
        return len(self.arrays["action"])


def _validate_batch(batch: Mapping[str, Any]) -> _Batch:
    """Check names, dtypes and shapes of a transition batch and take C-contiguous copies of its arrays."""
    if not isinstance(batch, Mapping):
        raise ValueError(f"a transition batch is a mapping of arrays, got {type(batch).__name__}")
    missing = [k for k in (*TRANSITION_FIELDS, *TRANSITION_METADATA) if k not in batch]
    if missing:
        raise ValueError(f"transition batch lacks {', '.join(missing)}")
    metadata: dict[str, Any] = {}
    for name, tp in TRANSITION_METADATA.items():
        value = batch[name]
        if tp is int and isinstance(value, numbers.Integral) and not isinstance(value, bool):
            metadata[name] = int(value)
        elif tp is str and isinstance(value, str):
            metadata[name] = value
        else:
            raise ValueError(f"transition batch {name!r} must be {tp.__name__}, got {value!r}")
    arrays: dict[str, np.ndarray] = {}
    for name, field in TRANSITION_FIELDS.items():
        value = np.asarray(batch[name])
        if not np.can_cast(value.dtype, field.dtype, "safe"):
            raise ValueError(f"transition batch {name!r} has dtype {value.dtype}, expected {field.dtype}")
        if value.ndim != field.row_ndim + 1 or 0 in value.shape[1:]:
            raise ValueError(f"transition batch {name!r} has shape {value.shape}, expected "
                             f"{field.row_ndim + 1} non-empty dimensions (batch first)")
        arrays[name] = np.array(value, dtype=field.dtype, order="C", copy=True)
    sizes = {len(a) for a in arrays.values()}
    if len(sizes) != 1:
        raise ValueError(f"transition batch arrays disagree on the batch size: {sorted(sizes)}")
    b, c, k, f = arrays["obs"].shape
    for name, spec in ARRAY_FIELDS.items():  # every shape follows from obs's, as on the wire
        shape = spec.shape(batch=b, n_candidates=c, history=k, n_features=f)
        if arrays[name].shape != shape:
            raise ValueError(f"transition batch {name!r} has shape {arrays[name].shape}, expected {shape}")
    return _Batch(arrays, metadata)


def _nested_rows(array: np.ndarray, levels: tuple[str, ...]) -> list[Any]:
    """The JSON value of each row of ``array`` (batch first): numpy scalars or 1-D views that orjson writes
    as shortest float32 decimals, nested in objects keyed by ``levels``. Views are cut for the whole batch at
    once, several times faster than walking each row."""
    if not levels:
        return list(array)
    inner = _nested_rows(array.reshape(-1, *array.shape[2:]), levels[1:])
    n = array.shape[1]
    return [[{levels[0]: value} for value in inner[i * n:(i + 1) * n]] for i in range(len(array))]


def _unnest(value: Any, levels: tuple[str, ...]) -> Any:
    if not levels:
        return value
    return [_unnest(item[levels[0]], levels[1:]) for item in value]


def _encode_rows(batch: _Batch) -> list[bytes]:
    size = batch.size
    columns = {name: _nested_rows(batch.arrays[name], field.levels) for name, field in TRANSITION_FIELDS.items()}
    return [orjson.dumps({**batch.metadata, "batch_row": i, "batch_size": size,
                          **{name: column[i] for name, column in columns.items()}}, option=_JSON_OPTIONS)
            for i in range(size)]


def transition_rows(batch: Mapping[str, Any]) -> list[bytes]:
    """Validate a transition batch and return the ``/transitions`` JSON message of each of its rows.

    ``batch`` holds the arrays of ``TRANSITION_FIELDS`` stacked on axis 0 (any dtype that casts safely to
    the listed one) and the scalars of ``TRANSITION_METADATA``; a bad batch raises ValueError.
    """
    return _encode_rows(_validate_batch(batch))


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def _coerce(value: Any, tp: type) -> Any:
    """``value`` as ``tp`` (str, int, float or bool) without guessing: '3' is no int, 2 is no bool."""
    value = _scalar(value)
    if tp is str and isinstance(value, str):
        return value
    if tp is bool and isinstance(value, (bool, int)) and value in (0, 1):
        return bool(value)
    if tp is int and isinstance(value, numbers.Integral) and not isinstance(value, bool):
        return int(value)
    if tp is float and isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    raise ValueError(f"expected {tp.__name__}, got {value!r}")


def _dumps(message: dict[str, Any], what: str) -> bytes:
    try:
        return orjson.dumps(message)
    except orjson.JSONEncodeError as exc:  # an int beyond 64 bits, say
        raise ValueError(f"{what} cannot be written as JSON: {exc}") from None


def _encode_episode(summary: Mapping[str, Any]) -> bytes:
    if not isinstance(summary, Mapping):
        raise ValueError(f"an episode summary is a mapping, got {type(summary).__name__}")
    missing = [k for k in EPISODE_FIELDS if k not in summary]
    if missing:
        raise ValueError(f"episode summary lacks {', '.join(missing)}")
    message: dict[str, Any] = {}
    for name, value in summary.items():
        tp = EPISODE_FIELDS.get(name)
        value = _scalar(value)
        if name == _UNDEFINED_UNLESS_SUCCESS and (value is None or (isinstance(value, float) and math.isnan(value))):
            continue
        if tp is float and isinstance(value, numbers.Real) and not math.isfinite(value):
            raise ValueError(f"episode summary {name!r}: must be finite, got {value!r}")
        if tp is None and not isinstance(value, (str, int, float, type(None))):
            raise ValueError(f"episode summary {name!r}: extra keys must be scalars, got {value!r}")
        try:
            message[str(name)] = value if tp is None else _coerce(value, tp)
        except ValueError as exc:
            raise ValueError(f"episode summary {name!r}: {exc}") from None
    return _dumps(message, "episode summary")


def _encode_stats(stats: Mapping[str, Any]) -> tuple[bytes, dict[str, str]]:
    if not isinstance(stats, Mapping):
        raise ValueError(f"learner stats are a mapping, got {type(stats).__name__}")
    message: dict[str, Any] = {}
    types: dict[str, str] = {}
    for name, value in stats.items():
        value = _scalar(value)
        if not isinstance(name, str) or not isinstance(value, (str, numbers.Real)):
            raise ValueError(f"learner stats map names to numbers, booleans or strings; got {name!r}: {value!r}")
        types[name] = "boolean" if isinstance(value, bool) else "string" if isinstance(value, str) else "number"
        if not (isinstance(value, float) and not math.isfinite(value)):
            message[name] = value
    return _dumps(message, "learner stats"), types


# ---------------------------------------------------------------------------------------------------------
# Decoding

def _decode_transition_row(data: bytes) -> tuple[tuple[Any, ...], int, dict[str, np.ndarray]]:
    message = orjson.loads(data)
    key = tuple(tp(message[name]) for name, tp in TRANSITION_METADATA.items()) + (int(message["batch_size"]),)
    row = {}
    for name, field in TRANSITION_FIELDS.items():
        value = np.asarray(_unnest(message[name], field.levels), dtype=field.dtype)
        if value.ndim != field.row_ndim:
            raise ValueError(f"{name} has {value.ndim} dimensions, expected {field.row_ndim}")
        row[name] = value
    return key, int(message["batch_row"]), row


def _decode_flat(data: bytes, float_keys: Iterable[str]) -> dict[str, Any]:
    message = orjson.loads(data)
    if not isinstance(message, dict):
        raise ValueError("expected a JSON object")
    for name in float_keys:
        if name in message:
            message[name] = float("nan") if message[name] is None else float(message[name])
    return message


_EPISODE_FLOATS = [name for name, tp in EPISODE_FIELDS.items() if tp is float]



# ---------------------------------------------------------------------------------------------------------
# File names

_LOG_NAME = re.compile(r"^(?P<prefix>.+)-(?P<index>\d+)\.mcap$")


def _indexed_logs(run_dir: Path, prefix: str) -> list[tuple[int, Path]]:
    found = []
    for path in run_dir.iterdir():
        match = _LOG_NAME.match(path.name)
        if match and match["prefix"] == prefix and path.is_file():
            found.append((int(match["index"]), path))
    return sorted(found)
