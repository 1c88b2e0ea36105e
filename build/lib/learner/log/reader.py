"""Reading: :func:`iter_log` reads a log back as Records in the order written, from finalized files and from
files cut by a crash alike (up to the last complete chunk, stepping over corrupt records), and says in a
:class:`ReadReport` what it could not read."""

from __future__ import annotations

import dataclasses
import functools
import io
import logging
import math
import os
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import orjson
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.summary import Summary
from mcap.well_known import MessageEncoding

from learner.log.schema import (
    TOPIC_EPISODES, TOPIC_STATS, TOPIC_TRANSITIONS, TRANSITION_FIELDS, TRANSITION_METADATA, LogError, _decode_flat,
    _decode_transition_row, _EPISODE_FLOATS, _indexed_logs,
)

log = logging.getLogger("learner.log")

_MAGIC = b"\x89MCAP0\r\n"
_FRAME = struct.Struct("<BQ")  # opcode, record length: the framing of every MCAP record
# What parsing untrusted bytes can raise, from mcap's record readers, zstd and numpy; caught per record.
_PARSE_ERRORS = (McapError, ValueError, TypeError, KeyError, IndexError, struct.error, OverflowError,
                 zstandard.ZstdError, MemoryError)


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
