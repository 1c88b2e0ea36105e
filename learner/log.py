"""The run's MCAP log: every transition, episode summary and learner stat the learner accepts, and its reader.

Layout. ``McapRecorder(run_dir)`` writes ``run_dir/log-0000.mcap``, ``log-0001.mcap``, ... (zstd chunks, full
index and summary), starting after the highest index already there so a resumed run never overwrites, and
rotating to the next file once one reaches ``max_bytes``. Three channels, all message encoding ``json`` with a
``jsonschema`` schema, so Foxglove (and Lichtblick) show every field:

- ``/transitions``: one message per transition (row of a batch), keyed like the SPEC section 4 batch:
  ``actor``, ``incarnation``, ``seq``, ``policy_version``, ``batch_row`` and ``batch_size`` (where the row sat
  in its batch), then one value per array field of ``TRANSITION_FIELDS``. Multi-dimensional rows become
  lists of named objects because Foxglove's JSON Schema parser accepts no arrays of arrays: ``obs[c]`` is
  candidate ``c``, ``obs[c].history[j].features`` its 16 features at history step ``j``.
- ``/episodes``: one message per episode summary (``EPISODE_FIELDS``).
- ``/stats``: learner scalars (any flat ``{name: number | bool | str}``); the schema lists the names seen first.

Numbers. Floats are written as the shortest decimal that reads back to the same float32 (orjson), so f4
arrays round-trip bit for bit. JSON has no NaN or infinity, and Foxglove rejects a schema whose field type is
``["number", "null"]``, so a value that is undefined is left out: ``time_to_goal`` of a failed episode (the
one episode field the schema does not require) and a learner stat without a value yet; both read back as
NaN. A non-finite transition value (an actor's bug) is written as ``null``, outside the schema, read back as
NaN and counted in ``RecorderStats.nonfinite_values``.

Hot path. ``write_*`` validates and copies on the caller's thread (a few microseconds per transition) and hands
the work to one background thread, which JSON-encodes, compresses and writes. The hand-off queue is bounded:
when it is full the caller blocks (backpressure, with a logged warning and ``RecorderStats.blocked_*``), so
nothing is dropped. ``bench/log.py`` prints the figures behind this choice.

Integrity. Chunks, the data section and the summary each carry a CRC, and the writer holds an exclusive
``flock`` on a file while it writes it, so ``info`` tells a finalized file from a damaged one, and a file
being written from one whose writer died.

Crash safety. Chunks end only between batches, and the file is flushed to the OS after every chunk and at
least every ``flush_interval`` seconds, so after SIGKILL everything up to the last complete chunk is readable
(``iter_log`` reads it; ``recover`` rewrites a clean, finalized file). Files are written in place rather
than through a temp file because a crash must leave them readable under their own name.

Signals. The recorder installs no signal handler; the learner owns them. Its SIGINT/SIGTERM handler should
make the main loop stop and call ``close()`` (or leave the ``with`` block), which drains the queue, writes
the summary and index and fsyncs. ``close()`` is also safe to call from a handler on the main thread, and an
``atexit`` hook closes a recorder still open at interpreter exit.

CLI: ``python -m learner.log info PATH...`` and ``python -m learner.log recover SRC DST``.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import dataclasses
import datetime
import functools
import io
import logging
import math
import numbers
import os
import queue
import re
import struct
import sys
import threading
import time
import zlib
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import orjson
import zstandard

try:
    import fcntl
except ImportError:  # Windows: no advisory locks, so `info` cannot tell a live writer from a dead one
    fcntl = None
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

log = logging.getLogger(__name__)

MiB = 1 << 20
TOPIC_TRANSITIONS = "/transitions"
TOPIC_EPISODES = "/episodes"
TOPIC_STATS = "/stats"
LOG_FORMAT_VERSION = "1"
_LIBRARY = f"haven learner.log v{LOG_FORMAT_VERSION}; {LIBRARY_IDENTIFIER}"
_CHANNEL_METADATA = {"haven_log_version": LOG_FORMAT_VERSION}
_MAGIC = b"\x89MCAP0\r\n"
_FRAME = struct.Struct("<BQ")  # opcode, record length: the framing of every MCAP record
_JSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY
# What parsing untrusted bytes can raise, from mcap's record readers, zstd and numpy; caught per record.
_PARSE_ERRORS = (McapError, ValueError, TypeError, KeyError, IndexError, struct.error, OverflowError,
                 zstandard.ZstdError, MemoryError)


class LogError(Exception):
    """A log that cannot be read (missing, not MCAP) or a recorder whose writer thread failed."""


class RecorderClosedError(RuntimeError):
    """A write to a recorder after ``close()``."""


@dataclasses.dataclass(frozen=True)
class ArrayField:
    """One array of a transition batch: dtype, and the shape of one row as nested JSON."""

    dtype: np.dtype
    row_ndim: int
    """Dimensions of one row (the batch axis removed)."""
    levels: tuple[str, ...]
    """Object keys that nest the inner dimensions (length ``row_ndim - 1``; empty for 0-D and 1-D rows)."""
    description: str


_F4, _U1, _I8 = np.dtype("<f4"), np.dtype("u1"), np.dtype("<i8")
_OBS_LEVELS = ("history", "features")
TRANSITION_FIELDS: dict[str, ArrayField] = {
    "obs": ArrayField(_F4, 3, _OBS_LEVELS, "(C, k, 16) float32: obs[c].history[j].features of candidate c"),
    "obs_mask": ArrayField(_U1, 1, (), "(C,) uint8: validity mask of the candidates (SPEC 2)"),
    "pad_mask": ArrayField(_U1, 1, (), "(k,) uint8: padding mask of the history steps (SPEC 2)"),
    "action": ArrayField(_I8, 0, (), "int64: index of the chosen candidate"),
    "reward": ArrayField(_F4, 0, (), "float32: SMDP return over the decision"),
    "discount": ArrayField(_F4, 0, (), "float32: gamma^tau"),
    "next_obs": ArrayField(_F4, 3, _OBS_LEVELS, "(C, k, 16) float32: features at the next decision"),
    "next_obs_mask": ArrayField(_U1, 1, (), "(C,) uint8: candidate validity at the next decision"),
    "next_pad_mask": ArrayField(_U1, 1, (), "(k,) uint8: history padding at the next decision"),
    "terminal": ArrayField(_U1, 0, (), "uint8: 1 if the episode ended in a terminal state"),
    "truncated": ArrayField(_U1, 0, (), "uint8: 1 if the episode was cut by the step cap"),
    "priority": ArrayField(_F4, 0, (), "float32: initial replay priority from the actor"),
}
TRANSITION_METADATA: dict[str, type] = {"actor": str, "incarnation": str, "seq": int, "policy_version": int}
"""Per-batch scalars of a transition batch, repeated in every row's message."""
# next_* arrays must match the shape of their current-state twin; masks follow obs's C and k.
_SAME_SHAPE = {"next_obs": "obs", "next_obs_mask": "obs_mask", "next_pad_mask": "pad_mask"}

EPISODE_FIELDS: dict[str, type] = {
    "actor": str, "episode": int, "map_seed": int, "episode_seed": int, "policy": str, "policy_version": int,
    "epsilon": float, "success": bool, "collision": bool, "path_length": float, "time_to_goal": float,
    "exposure": float, "min_clearance": float, "return": float, "steps": int, "decisions": int,
}
"""Keys an episode summary must have (SPEC section 4) and the type each is written as; extra scalar keys are
kept."""
_UNDEFINED_UNLESS_SUCCESS = "time_to_goal"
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
    obs = arrays["obs"].shape
    expected = {"obs_mask": obs[:2], "pad_mask": (obs[0], obs[2])}
    expected.update({twin: arrays[base].shape for twin, base in _SAME_SHAPE.items()})
    for name, shape in expected.items():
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


def encode_transitions(batch: Mapping[str, Any]) -> list[bytes]:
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
# Writing

@dataclasses.dataclass
class RecorderStats:
    """Counters of a recorder, updated as its writer thread works."""

    transitions: int = 0
    episodes: int = 0
    stats: int = 0
    files: int = 0
    chunks: int = 0
    bytes: int = 0
    """Bytes handed to the OS so far, over every file."""
    nonfinite_values: int = 0
    """Non-finite floats in transitions (written as null, read back as NaN)."""
    blocked_writes: int = 0
    """Writes that found the queue full and waited (backpressure)."""
    blocked_seconds: float = 0.0


class _LogFile:
    """One MCAP file being written: an mcap Writer that leaves chunk boundaries to us."""

    def __init__(self, path: Path):
        self.path = path
        self._stream = open(path, "xb")  # never clobber an existing log
        if fcntl is not None:  # released when the file is closed or the process dies: see _being_written
            with contextlib.suppress(OSError):  # a file system without locks: info just cannot tell
                fcntl.flock(self._stream.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        # The Writer would close chunks by size in mid-batch; a limit it never reaches leaves that to flush().
        self._writer = Writer(self._stream, chunk_size=1 << 62, compression=CompressionType.ZSTD,
                              enable_data_crcs=True)
        self._writer.start(library=_LIBRARY)
        self._stream.flush()
        self._channels: dict[str, int] = {}
        self.pending = 0
        """Message bytes not yet in a written chunk."""

    def channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        if topic not in self._channels:
            schema_id = self._writer.register_schema(schema_name, SchemaEncoding.JSONSchema, schema)
            self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.JSON, schema_id, dict(_CHANNEL_METADATA))
        return self._channels[topic]

    def add(self, channel_id: int, data: bytes, log_time: int, sequence: int) -> None:
        self._writer.add_message(channel_id, log_time, data, log_time, sequence)
        self.pending += len(data)

    def flush_chunk(self) -> bool:
        """Write the open chunk, if any, and flush the file to the OS; True if a chunk was written."""
        if not self.pending:
            return False
        self._writer.flush()
        self.pending = 0
        return True

    @property
    def size(self) -> int:
        return self._stream.tell()

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer; fsync and close."""
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self._stream.close()

    def abandon(self) -> None:
        """Close without finalizing (after a failure): the file stays readable to its last chunk."""
        try:
            self._stream.close()
        except OSError:
            pass


_LOG_NAME = re.compile(r"^(?P<prefix>.+)-(?P<index>\d+)\.mcap$")


def _indexed_logs(run_dir: Path, prefix: str) -> list[tuple[int, Path]]:
    found = []
    for path in run_dir.iterdir():
        match = _LOG_NAME.match(path.name)
        if match and match["prefix"] == prefix and path.is_file():
            found.append((int(match["index"]), path))
    return sorted(found)


class McapRecorder:
    """Writes transitions, episode summaries and learner stats of a run to rotating MCAP files.

    ``McapRecorder(run_dir)`` creates ``run_dir`` if needed and writes ``{prefix}-NNNN.mcap`` there, starting
    after the highest existing index. Each ``write_*`` validates its input on the calling thread (bad input
    raises ValueError), then queues it for the writer thread; a full queue blocks the caller rather than drop
    anything. Safe to call from several threads. ``close()`` (or leaving a ``with`` block) finalizes the last
    file; a write after it raises RecorderClosedError. A failure of the writer thread (disk full, say) is
    raised as LogError by the next call.

    Args:
        run_dir: directory of the log files.
        prefix: file name prefix.
        max_bytes: a file is finished and the next one started once it reaches this size on disk; it
            overshoots by at most one chunk plus its summary.
        chunk_size: uncompressed bytes of messages per chunk (chunks end between batches, so a chunk holds
            whole batches); smaller chunks lose less in a crash and compress a little worse.
        queue_size: items (batches, episodes, stats) the writer thread may lag behind.
        flush_interval: seconds after which a partly filled chunk is written anyway, bounding what a crash
            loses when data arrives slowly.
    """

    def __init__(self, run_dir: str | os.PathLike[str], *, prefix: str = "log", max_bytes: int = 256 * MiB,
                 chunk_size: int = 1 * MiB, queue_size: int = 256, flush_interval: float = 5.0):
        if chunk_size <= 0 or max_bytes < chunk_size:
            raise ValueError(f"need 0 < chunk_size <= max_bytes, got {chunk_size} and {max_bytes}")
        if queue_size < 1 or not flush_interval > 0:
            raise ValueError(f"need queue_size >= 1 and flush_interval > 0, got {queue_size}, {flush_interval}")
        if not prefix or "/" in prefix or os.sep in prefix:
            raise ValueError(f"prefix must be a plain file name part, got {prefix!r}")
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.prefix = prefix
        self.max_bytes = max_bytes
        self.chunk_size = chunk_size
        self.flush_interval = flush_interval
        self.stats = RecorderStats()
        existing = _indexed_logs(self.run_dir, prefix)
        self._next_index = existing[-1][0] + 1 if existing else 0
        self._paths: list[Path] = []
        self._stats_fields: dict[str, str] = {}
        self._sequence = {TOPIC_TRANSITIONS: 0, TOPIC_EPISODES: 0, TOPIC_STATS: 0}
        self._finished_bytes = 0
        self._file = self._open_next()  # opened here so a bad run_dir fails in the constructor
        self._last_flush = time.monotonic()
        self._queue: queue.Queue[tuple[Any, ...]] = queue.Queue(maxsize=queue_size)
        self._lock = threading.RLock()  # reentrant: close() may run in a signal handler inside a write
        self._busy: int | None = None  # thread inside a queue operation (which holds the queue's lock)
        self._closed = self._close_sent = self._close_deferred = False
        self._error: BaseException | None = None
        self._last_block_warning = -float("inf")
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()
        atexit.register(self.close)

    # -- caller side ------------------------------------------------------------------------------------

    @property
    def paths(self) -> list[Path]:
        """Files written so far, the open one last."""
        return list(self._paths)

    def write_transitions(self, batch: Mapping[str, Any], log_time_ns: int | None = None) -> None:
        """Queue a transition batch (keys of ``TRANSITION_FIELDS`` and ``TRANSITION_METADATA``, SPEC 4).

        The arrays are copied, so the caller may reuse them. ``log_time_ns`` defaults to now (Unix ns).
        """
        validated = _validate_batch(batch)
        self._put(("transitions", validated, _now(log_time_ns)))

    def write_episode(self, summary: Mapping[str, Any], log_time_ns: int | None = None) -> None:
        """Queue an episode summary (keys of ``EPISODE_FIELDS``; extra scalar keys are kept)."""
        self._put(("episode", _encode_episode(summary), _now(log_time_ns)))

    def write_stats(self, stats: Mapping[str, Any], log_time_ns: int | None = None) -> None:
        """Queue a flat dict of learner scalars (numbers, booleans or strings)."""
        self._put(("stats", *_encode_stats(stats), _now(log_time_ns)))

    def flush(self) -> None:
        """Block until everything queued so far is in a written chunk, handed to the OS."""
        done = threading.Event()
        self._put(("flush", done))
        while not done.wait(0.5):
            self._raise_if_failed()

    def close(self) -> None:
        """Write what is queued, finalize the open file (summary, index, footer) and stop; idempotent.

        Raises LogError if the writer thread failed. From a signal handler that interrupted this thread
        inside a write, the close completes as that write returns or unwinds (the queue's own lock may be
        held, so waiting on it here could deadlock).
        """
        if self._busy == threading.get_ident():
            self._closed = self._close_deferred = True
            return
        with self._lock:
            self._closed = True
            if not self._close_sent and self._error is None:
                self._put(("close",), closing=True)
                self._close_sent = True
        self._thread.join()
        atexit.unregister(self.close)
        self._raise_if_failed()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _put(self, item: tuple[Any, ...], closing: bool = False) -> None:
        try:
            with self._lock:
                self._busy = threading.get_ident()
                try:
                    # Checked once busy is set: a close() from a signal handler before this line has already
                    # queued its sentinel; one after it waits for this item (see close).
                    if self._closed and not closing:
                        raise RecorderClosedError("the MCAP recorder is closed")
                    self._raise_if_failed()
                    self._enqueue(item)
                finally:
                    self._busy = None
        finally:
            if self._close_deferred and not closing:
                self._close_deferred = False
                self.close()

    def _enqueue(self, item: tuple[Any, ...]) -> None:
        try:
            self._queue.put_nowait(item)
            return
        except queue.Full:
            pass
        started = time.monotonic()
        self.stats.blocked_writes += 1
        if started - self._last_block_warning > 60.0:
            self._last_block_warning = started
            log.warning("MCAP recorder queue is full (%d items): the writer lags, blocking the caller",
                        self._queue.maxsize)
        while True:
            try:
                self._queue.put(item, timeout=0.5)
                break
            except queue.Full:
                self._raise_if_failed()
        self.stats.blocked_seconds += time.monotonic() - started

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise LogError(f"the MCAP writer thread failed: {self._error!r}") from self._error

    # -- writer thread ----------------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while True:
                try:
                    item = self._queue.get(timeout=self.flush_interval)
                except queue.Empty:
                    self._flush_chunk()
                    continue
                kind = item[0]
                if kind == "close":
                    break
                if kind == "flush":
                    self._flush_chunk()
                    item[1].set()
                    continue
                self._write_item(item)
                if self._file.pending >= self.chunk_size or (
                        time.monotonic() - self._last_flush >= self.flush_interval):
                    self._flush_chunk()
                if self._file.size >= self.max_bytes:
                    self._finish_file()
                    self._file = self._open_next()
            self._finish_file()
        except BaseException as exc:  # noqa: BLE001 - reported to the caller by the next write or close
            self._error = exc
            log.error("MCAP writer thread failed; %s stays readable to its last chunk", self._file.path,
                      exc_info=exc)
            self._file.abandon()

    def _write_item(self, item: tuple[Any, ...]) -> None:
        kind, *payload, log_time = item
        if kind == "transitions":
            batch: _Batch = payload[0]
            channel = self._file.channel(TOPIC_TRANSITIONS, "haven.Transition", transition_schema())
            for data in _encode_rows(batch):
                self._add(channel, TOPIC_TRANSITIONS, data, log_time)
            self.stats.transitions += batch.size
            self.stats.nonfinite_values += sum(
                int(np.count_nonzero(~np.isfinite(a))) for a in batch.arrays.values() if a.dtype.kind == "f")
        elif kind == "episode":
            channel = self._file.channel(TOPIC_EPISODES, "haven.Episode", episode_schema())
            self._add(channel, TOPIC_EPISODES, payload[0], log_time)
            self.stats.episodes += 1
        else:
            data, types = payload
            for name, tp in types.items():
                self._stats_fields.setdefault(name, tp)
            channel = self._file.channel(TOPIC_STATS, "haven.LearnerStats", _stats_schema(self._stats_fields))
            self._add(channel, TOPIC_STATS, data, log_time)
            self.stats.stats += 1

    def _add(self, channel: int, topic: str, data: bytes, log_time: int) -> None:
        self._file.add(channel, data, log_time, self._sequence[topic])
        self._sequence[topic] += 1

    def _flush_chunk(self) -> None:
        if self._file.flush_chunk():
            self.stats.chunks += 1
            self.stats.bytes = self._finished_bytes + self._file.size
        self._last_flush = time.monotonic()

    def _open_next(self) -> _LogFile:
        path = self.run_dir / f"{self.prefix}-{self._next_index:04d}.mcap"
        self._next_index += 1
        log_file = _LogFile(path)
        self._paths.append(path)
        self.stats.files += 1
        return log_file

    def _finish_file(self) -> None:
        if self._file.pending:
            self.stats.chunks += 1
        self._file.finish()
        self._finished_bytes += self._file.path.stat().st_size
        self.stats.bytes = self._finished_bytes


def _now(log_time_ns: int | None) -> int:
    if log_time_ns is None:
        return time.time_ns()
    if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, numbers.Integral) or log_time_ns < 0:
        raise ValueError(f"log_time_ns must be a non-negative integer (ns), got {log_time_ns!r}")
    return int(log_time_ns)


# ---------------------------------------------------------------------------------------------------------
# Reading

@dataclasses.dataclass(frozen=True)
class Record:
    """One decoded log entry.

    ``kind`` is 'transitions' (``data`` is a batch like the one written: arrays of ``TRANSITION_FIELDS`` in
    their dtypes, stacked on axis 0, plus ``TRANSITION_METADATA``), 'episode' or 'stats' (flat dicts; null
    floats read back as NaN). ``log_time`` is in ns; ``path`` is the file it came from.
    """

    kind: str
    data: dict[str, Any]
    log_time: int
    path: Path


@dataclasses.dataclass
class ReadReport:
    """What a read found: which files were finalized, and what could not be read."""

    files: list[Path] = dataclasses.field(default_factory=list)
    finalized: list[Path] = dataclasses.field(default_factory=list)
    """Files with a summary, footer and closing magic."""
    damaged: list[Path] = dataclasses.field(default_factory=list)
    """Finalized files whose data section or summary no longer matches its CRC: bytes changed after writing
    (``recover`` rewrites what is readable)."""
    bytes_total: int = 0
    bytes_unreadable: int = 0
    """Bytes of incomplete trailing records (a crash) and of complete records that failed to parse."""
    corrupt_records: int = 0
    """Complete records that failed to parse (a CRC mismatch, say); reading goes on after them."""
    messages: int = 0
    """MCAP messages read."""
    skipped_messages: int = 0
    """Messages that could not be decoded (unknown channel or topic, malformed JSON)."""
    partial_batches: int = 0
    """Transition batches read back with fewer rows than written."""
    records: int = 0
    """Records yielded."""

    @property
    def unfinalized(self) -> list[Path]:
        return [p for p in self.files if p not in self.finalized]

    @property
    def clean(self) -> bool:
        """Every file finalized and every byte and message read."""
        return not (self.unfinalized or self.damaged or self.bytes_unreadable or self.skipped_messages
                    or self.partial_batches)

    def summary(self) -> str:
        text = (f"{len(self.files)} file(s), {len(self.finalized)} finalized ({len(self.damaged)} damaged); "
                f"{self.records} records from {self.messages} messages")
        if not self.clean:
            text += (f"; {self.bytes_unreadable} of {self.bytes_total} bytes unreadable "
                     f"({self.corrupt_records} corrupt records), {self.skipped_messages} messages skipped, "
                     f"{self.partial_batches} partial batches")
        return text


def log_files(source: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], prefix: str = "log"
              ) -> list[Path]:
    """The MCAP files of ``source``: a file, a directory of ``{prefix}-NNNN.mcap`` files (in index order), a
    learner run directory (its ``log/`` directory, where ``python -m learner`` writes them) or an iterable
    of these. A missing path or a directory without logs raises LogError."""
    items = [source] if isinstance(source, (str, os.PathLike)) else list(source)
    paths: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir() and not _indexed_logs(path, prefix) and (path / "log").is_dir():
            path = path / "log"
        if path.is_dir():
            found = [p for _, p in _indexed_logs(path, prefix)]
            if not found:
                raise LogError(f"{path}: no {prefix}-NNNN.mcap files in this directory")
            paths.extend(found)
        elif path.is_file():
            paths.append(path)
        else:
            raise LogError(f"{path}: no such file or directory")
    return paths


def _records_of(opcode: int, body: bytes) -> list[Schema | Channel | Message]:
    """Schemas, channels and messages in one complete data-section record (a chunk or a bare record)."""
    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        return [r for r in breakup_chunk(Chunk.read(stream), validate_crc=True)
                if isinstance(r, (Schema, Channel, Message))]
    if opcode == Opcode.SCHEMA:
        return [Schema.read(stream)]
    if opcode == Opcode.CHANNEL:
        return [Channel.read(stream)]
    if opcode == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    return []  # header, metadata, attachments, message indexes: nothing to decode


def _read_magic(f: BinaryIO, path: Path) -> bytes:
    head = f.read(len(_MAGIC))
    if head != _MAGIC[: len(head)]:  # a shorter prefix of the magic is a file cut right after creation
        raise LogError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
    return head


def _read_summary(f: BinaryIO, size: int) -> Summary | None:
    """The summary section of a finalized file; None for a file cut short, or one without a summary."""
    if size < 2 * len(_MAGIC):
        return None
    f.seek(size - len(_MAGIC))
    if f.read(len(_MAGIC)) != _MAGIC:
        return None
    try:
        f.seek(0)
        return make_reader(f).get_summary()
    except _PARSE_ERRORS:
        return None


def _scan(path: Path, report: ReadReport) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """The messages of one MCAP file in file order, from a linear scan that stops at the last complete
    record (so a file cut by a crash reads to its last complete chunk) and steps over corrupt records."""
    with open(path, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        head = _read_magic(f, path)
        report.bytes_total += size
        # The summary of a finalized file repeats its channels, so chunks after a corrupt first chunk (which
        # defines them) still decode.
        summary = _read_summary(f, size)
        schemas = dict(summary.schemas) if summary else {}
        channels = dict(summary.channels) if summary else {}
        f.seek(len(head))
        position = len(head)
        in_summary = False
        # CRC-32 of the data section (magic included) and of the summary, checked against DataEnd and Footer.
        crc = zlib.crc32(head)
        crc_ok = True
        while True:
            frame = f.read(_FRAME.size)
            if len(frame) < _FRAME.size:
                break
            opcode, length = _FRAME.unpack(frame)
            if length > size - position - _FRAME.size:  # runs past the end: cut mid-write, or garbage
                break
            body = f.read(length)
            position += _FRAME.size + length
            if opcode == Opcode.FOOTER:
                if f.read(len(_MAGIC)) == _MAGIC and position + len(_MAGIC) == size:
                    report.finalized.append(path)
                    position = size
                    # The summary CRC covers the footer up to its own field; 0 means none was written.
                    written = struct.unpack_from("<I", body, 16)[0] if length >= 20 else 0
                    crc_ok &= written in (0, zlib.crc32(frame + body[:16], crc))
                    if not crc_ok:
                        report.damaged.append(path)
                break
            if opcode == Opcode.DATA_END:
                in_summary = True  # the summary repeats schemas and channels: nothing new to read
                written = struct.unpack_from("<I", body)[0] if length >= 4 else 0
                crc_ok = written in (0, crc)
                crc = 0
                continue
            crc = zlib.crc32(body, zlib.crc32(frame, crc))
            if in_summary:
                continue
            try:
                records = _records_of(opcode, body)
            except _PARSE_ERRORS:
                report.corrupt_records += 1
                report.bytes_unreadable += _FRAME.size + length
                continue
            for record in records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif record.channel_id in channels:
                    channel = channels[record.channel_id]
                    yield schemas.get(channel.schema_id), channel, record
                else:
                    report.messages += 1
                    report.skipped_messages += 1
        report.bytes_unreadable += size - position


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


@functools.lru_cache(maxsize=64)
def _number_properties(schema: bytes) -> tuple[str, ...]:
    """The top-level properties a JSON Schema types as numbers (what a writer leaves out when undefined)."""
    try:
        properties = orjson.loads(schema).get("properties", {})
        return tuple(name for name, spec in properties.items() if spec.get("type") == "number")
    except (orjson.JSONDecodeError, AttributeError):
        return ()


class _BatchAssembler:
    """Regroups consecutive row messages into the batches they were written as."""

    def __init__(self, report: ReadReport):
        self._report = report
        self._rows: list[dict[str, np.ndarray]] = []
        self._key: tuple[Any, ...] = ()  # batch metadata + batch size, shared by every row of a batch
        self._first_row = self._next_row = self._log_time = 0
        self._path = Path()

    def add(self, key: tuple[Any, ...], index: int, row: dict[str, np.ndarray], log_time: int,
            path: Path) -> Iterator[Record]:
        """Take one row; yield the batch it completes, and any unfinished batch it cannot belong to."""
        continues = (key, log_time, path, index) == (self._key, self._log_time, self._path, self._next_row)
        if self._rows and not continues:
            yield from self.finish()
        if not self._rows:
            self._key, self._first_row, self._log_time, self._path = key, index, log_time, path
        self._rows.append(row)
        self._next_row = index + 1
        if self._next_row >= key[-1]:
            yield from self.finish()

    def finish(self) -> Iterator[Record]:
        """Yield the rows gathered so far as a batch (counted as partial unless all of them are there)."""
        if not self._rows:
            return
        rows, self._rows = self._rows, []
        if self._first_row != 0 or len(rows) != self._key[-1]:
            self._report.partial_batches += 1
        try:
            batch: dict[str, Any] = {name: np.stack([r[name] for r in rows]) for name in TRANSITION_FIELDS}
        except ValueError:  # rows of one batch that disagree in shape: corrupt
            self._report.skipped_messages += len(rows)
            return
        batch.update(zip(TRANSITION_METADATA, self._key[:-1]))
        self._report.records += 1
        yield Record("transitions", batch, self._log_time, self._path)


_KINDS = {TOPIC_TRANSITIONS: "transitions", TOPIC_EPISODES: "episode", TOPIC_STATS: "stats"}


def iter_log(source: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], *,
             kinds: Iterable[str] | None = None, report: ReadReport | None = None) -> Iterator[Record]:
    """Read a log back as Records, in the order written.

    ``source`` is a file, a run directory or a list of them (see ``log_files``). Finalized files and files
    cut by a crash both read without raising, up to the last complete chunk; pass a ``ReadReport`` to learn
    what was unreadable (it is also logged as a warning). ``kinds`` keeps only some of 'transitions',
    'episode' and 'stats'. A path that is missing or not MCAP raises LogError.
    """
    wanted = set(_KINDS.values()) if kinds is None else set(kinds)
    if not wanted <= set(_KINDS.values()):
        raise ValueError(f"unknown kinds {sorted(wanted - set(_KINDS.values()))}")
    report = ReadReport() if report is None else report
    paths = log_files(source)
    for path in paths:  # fail before yielding anything rather than halfway through a run
        with open(path, "rb") as f:
            _read_magic(f, path)
    report.files.extend(paths)
    batches = _BatchAssembler(report)
    for path in paths:
        for schema, channel, message in _scan(path, report):
            report.messages += 1
            kind = _KINDS.get(channel.topic)
            if kind is None or channel.message_encoding != MessageEncoding.JSON:
                report.skipped_messages += 1
                continue
            if kind not in wanted:
                continue
            try:
                if kind == "transitions":
                    key, index, row = _decode_transition_row(message.data)
                else:
                    data = _decode_flat(message.data, _EPISODE_FLOATS if kind == "episode" else ())
                    for name in _number_properties(schema.data if schema else b""):
                        data.setdefault(name, math.nan)  # a number left out had no value
            except (*_PARSE_ERRORS, orjson.JSONDecodeError):
                report.skipped_messages += 1
                continue
            if kind == "transitions":
                yield from batches.add(key, index, row, message.log_time, path)
                continue
            yield from batches.finish()
            if kind == "stats":
                data = {k: float("nan") if v is None else v for k, v in data.items()}
            report.records += 1
            yield Record(kind, data, message.log_time, path)
        yield from batches.finish()  # a batch never spans files
    if not report.clean:
        log.warning("MCAP log read: %s", report.summary())


def iter_transitions(source: str | os.PathLike[str] | Iterable[str | os.PathLike[str]], *,
                     report: ReadReport | None = None) -> Iterator[dict[str, Any]]:
    """The transition batches of a log, as written (for offline training); see ``iter_log``."""
    for record in iter_log(source, kinds=("transitions",), report=report):
        yield record.data


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, overwrite: bool = False
            ) -> ReadReport:
    """Rewrite the readable part of ``src`` (a file cut by a crash, say) as a clean, finalized ``dst``.

    Every schema, channel and message up to the last complete chunk is copied unchanged; ``dst`` appears
    atomically. Returns the report of reading ``src``. Raises LogError if ``src`` is not MCAP or ``dst``
    exists (unless ``overwrite``).
    """
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise LogError(f"{src}: no such file")
    if dst.exists() and not overwrite:
        raise LogError(f"{dst} exists; pass overwrite=True (--force) to replace it")
    report = ReadReport(files=[src])
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as stream:
            writer = Writer(stream, compression=CompressionType.ZSTD, enable_data_crcs=True)
            writer.start(library=_LIBRARY)
            channel_ids: dict[int, int] = {}
            schema_ids: dict[int, int] = {}
            for schema, channel, message in _scan(src, report):
                report.messages += 1
                if channel.id not in channel_ids:
                    if schema is not None and schema.id not in schema_ids:
                        schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                    channel_ids[channel.id] = writer.register_channel(
                        channel.topic, channel.message_encoding, schema_ids[schema.id] if schema else 0,
                        channel.metadata)
                writer.add_message(channel_ids[channel.id], message.log_time, message.data,
                                   message.publish_time, message.sequence)
                report.records += 1
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)
    return report


# ---------------------------------------------------------------------------------------------------------
# Command line

@dataclasses.dataclass
class _FileInfo:
    path: Path
    size: int
    state: str
    counts: dict[str, int]
    start: int | None
    end: int | None


def _being_written(path: Path) -> bool:
    """Whether a live recorder holds the file's lock (a writer that died holds none)."""
    if fcntl is None:
        return False
    with open(path, "rb") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        except OSError:  # no locks on this file system
            return False
    return False


def _file_info(path: Path) -> _FileInfo:
    """What a full read of one file finds (every chunk and the CRCs checked; the summary is not trusted):
    counts and time range of the readable messages, and the file's state in words."""
    report = ReadReport(files=[path])
    counts: dict[str, int] = {}
    start = end = None
    for _, channel, message in _scan(path, report):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        start = message.log_time if start is None else min(start, message.log_time)
        end = message.log_time if end is None else max(end, message.log_time)
    lost = report.bytes_unreadable
    if path in report.finalized and not (report.damaged or lost):
        state = "finalized"
    elif path in report.finalized:
        state = (f"finalized but DAMAGED ({_human_bytes(lost)} unreadable, {report.corrupt_records} corrupt "
                 f"records{', CRC mismatch' if report.damaged else ''}): recover it to keep what is readable")
    elif _being_written(path):
        state = "being written (a running recorder holds it; it reads up to its last flushed chunk)"
    else:
        state = "NOT finalized: its writer stopped without closing it (a crash?); recover it"
        if lost:
            state += f", {_human_bytes(lost)} unreadable"
    return _FileInfo(path, report.bytes_total, state, counts, start, end)


def _human_bytes(n: int) -> str:
    if n < 1024:
        return f"{n} B"
    value = n / 1024
    for unit in ("KiB", "MiB"):
        if value < 1024:
            return f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} GiB"


def _utc(ns: int) -> str:
    return datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc).isoformat(timespec="milliseconds")


def _cmd_info(args: argparse.Namespace) -> int:
    infos = []
    failed = False
    for path in log_files(args.paths):
        try:
            info = _file_info(path)
        except (LogError, OSError) as exc:  # report it and go on with the other files
            print(f"error: {exc}", file=sys.stderr)
            failed = True
            continue
        infos.append(info)
        print(f"{info.path}  {_human_bytes(info.size)}  {info.state}")
    totals: dict[str, int] = {}
    for info in infos:
        for topic, n in info.counts.items():
            totals[topic] = totals.get(topic, 0) + n
    print("channel        messages")
    for topic in sorted(totals):
        print(f"{topic:<14} {totals[topic]}")
    starts = [i.start for i in infos if i.start is not None]
    ends = [i.end for i in infos if i.end is not None]
    if starts:
        print(f"time range     {_utc(min(starts))} .. {_utc(max(ends))} ({(max(ends) - min(starts)) / 1e9:.3f} s)")
    else:
        print("time range     (no messages)")
    return 1 if failed else 0


def _cmd_recover(args: argparse.Namespace) -> int:
    report = recover(args.src, args.dst, overwrite=args.force)
    print(f"wrote {args.dst}: {report.records} messages; {report.bytes_unreadable} bytes of {args.src} were "
          f"unreadable ({report.corrupt_records} corrupt records)")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m learner.log {info,recover}``; returns the exit status (1 on an unreadable input)."""
    parser = argparse.ArgumentParser(prog="python -m learner.log", description="Inspect and repair HAVEN's "
                                     "MCAP logs.")
    commands = parser.add_subparsers(dest="command", required=True)
    info = commands.add_parser("info", help="files, per-channel message counts and time range")
    info.add_argument("paths", nargs="+", help="MCAP files, directories of them or learner run directories")
    info.set_defaults(run=_cmd_info)
    rec = commands.add_parser("recover", help="rewrite a crashed (truncated) file as a clean, finalized one")
    rec.add_argument("src", help="the damaged MCAP file")
    rec.add_argument("dst", help="where to write the clean file")
    rec.add_argument("--force", action="store_true", help="replace DST if it exists")
    rec.set_defaults(run=_cmd_recover)
    args = parser.parse_args(argv)
    try:
        status = args.run(args)
        sys.stdout.flush()  # here, so a closed pipe is caught below rather than at interpreter exit
        return status
    except BrokenPipeError:  # `... | head` stopped reading: end quietly, like other command-line tools
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit-time flush fails silently
        return 1
    except (LogError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
