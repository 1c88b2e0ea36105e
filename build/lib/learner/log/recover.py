"""Recovery: rewrite the readable part of a log file (one cut by a crash, say) as a clean, finalized file."""

from __future__ import annotations

import os
from pathlib import Path

from mcap.writer import CompressionType, Writer

from learner.log.reader import ReadReport, _scan
from learner.log.schema import LIBRARY, LogError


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
            writer.start(library=LIBRARY)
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
