"""Writing: :class:`McapRecorder` validates and copies on the caller's thread and hands the work to one
background thread, which JSON-encodes, compresses and writes rotating MCAP files (see the package docstring
for the layout, the hot path, crash safety and signals)."""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import logging
import numbers
import os
import queue
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

try:
    import fcntl
except ImportError:  # Windows: no advisory locks, so `info` cannot tell a live writer from a dead one
    fcntl = None
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from learner.log.schema import (
    CHANNEL_METADATA, LIBRARY, TOPIC_EPISODES, TOPIC_STATS, TOPIC_TRANSITIONS, LogError, _Batch, _encode_episode,
    _encode_rows, _encode_stats, _indexed_logs, _stats_schema, _validate_batch, episode_schema, transition_schema,
)

log = logging.getLogger("learner.log")

MiB = 1 << 20


class RecorderClosedError(RuntimeError):
    """A write to a recorder after ``close()``."""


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
        self._writer.start(library=LIBRARY)
        self._stream.flush()
        self._channels: dict[str, int] = {}
        self.pending = 0
        """Message bytes not yet in a written chunk."""

    def channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        if topic not in self._channels:
            schema_id = self._writer.register_schema(schema_name, SchemaEncoding.JSONSchema, schema)
            self._channels[topic] = self._writer.register_channel(
                topic, MessageEncoding.JSON, schema_id, dict(CHANNEL_METADATA))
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
