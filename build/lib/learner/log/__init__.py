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
nothing is dropped. ``bench/log_throughput.py`` prints the figures behind this choice.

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

Modules, by role: ``schema`` (topics, the channels' JSON Schemas, derived from ``common.wire``, and the JSON
encoding of messages), ``writer`` (the recorder and its writer thread), ``reader`` (``iter_log``),
``recover`` and ``cli``. Their public names are importable from ``learner.log``.
"""

from learner.log.cli import main
from learner.log.reader import ReadReport, Record, iter_log, iter_transitions, log_files
from learner.log.recover import recover
from learner.log.schema import (
    EPISODE_FIELDS, LOG_FORMAT_VERSION, TOPIC_EPISODES, TOPIC_STATS, TOPIC_TRANSITIONS, TRANSITION_FIELDS,
    TRANSITION_METADATA, ArrayField, LogError, episode_schema, transition_rows, transition_schema,
)
from learner.log.writer import MiB, McapRecorder, RecorderClosedError, RecorderStats

__all__ = [
    "EPISODE_FIELDS", "LOG_FORMAT_VERSION", "MiB", "TOPIC_EPISODES", "TOPIC_STATS", "TOPIC_TRANSITIONS",
    "TRANSITION_FIELDS", "TRANSITION_METADATA", "ArrayField", "LogError", "McapRecorder", "ReadReport", "Record",
    "RecorderClosedError", "RecorderStats", "episode_schema", "iter_log", "iter_transitions", "log_files", "main",
    "recover", "transition_rows", "transition_schema",
]
