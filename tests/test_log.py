"""The MCAP recorder and reader: exact round trips, schemas Foxglove can parse, rotation, crashes, recovery."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from learner import log as mlog

REPO = Path(__file__).resolve().parents[1]


def make_batch(rng: np.random.Generator, size: int = 4, k: int = 3, seq: int = 0, actor: str = "actor-0",
               random_bits: bool = False) -> dict[str, Any]:
    """A transition batch in the SPEC section 4 layout; ``random_bits`` fills the floats with arbitrary
    finite float32 bit patterns (subnormals, extremes, -0.0) to test exactness."""

    def floats(*shape: int) -> np.ndarray:
        if not random_bits:
            return rng.normal(scale=5.0, size=shape).astype(np.float32)
        x = rng.integers(0, 2**32, size=shape, dtype=np.uint64).astype(np.uint32).view(np.float32)
        return np.where(np.isfinite(x), x, np.float32(-0.0))

    def mask(*shape: int) -> np.ndarray:
        return rng.integers(0, 2, size=shape).astype(np.uint8)

    return {
        "obs": floats(size, 9, k, 16), "obs_mask": mask(size, 9), "pad_mask": mask(size, k),
        "action": rng.integers(0, 9, size=size).astype(np.int64), "reward": floats(size),
        "discount": floats(size), "next_obs": floats(size, 9, k, 16), "next_obs_mask": mask(size, 9),
        "next_pad_mask": mask(size, k), "terminal": mask(size), "truncated": mask(size),
        "priority": floats(size), "actor": actor, "incarnation": "inc-1", "seq": seq, "policy_version": 7,
    }


def make_episode(episode: int, success: bool) -> dict[str, Any]:
    return {
        "actor": "actor-0", "episode": episode, "map_seed": 1000 + episode, "episode_seed": episode,
        "policy": "haven", "policy_version": 7, "epsilon": 0.25, "success": success, "collision": not success,
        "path_length": 21.5, "time_to_goal": 48.25 if success else float("nan"), "exposure": 3.5,
        "min_clearance": 0.125, "return": 150.0 if success else -210.0, "steps": 193, "decisions": 12,
    }


def assert_batch_equal(got: dict[str, Any], want: dict[str, Any]) -> None:
    assert set(got) == set(want)
    for name, value in want.items():
        if isinstance(value, np.ndarray):
            field = mlog.TRANSITION_FIELDS[name]
            assert got[name].dtype == field.dtype, name
            assert got[name].shape == value.shape, name
            assert got[name].tobytes() == value.astype(field.dtype).tobytes(), name  # bit for bit
        else:
            assert got[name] == value, name


def write_flushed_batches(run_dir: Path, n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """``n`` batches, each flushed into a chunk of its own, in a finalized file."""
    batches = [make_batch(rng, size=3, seq=i) for i in range(n)]
    with mlog.McapRecorder(run_dir) as recorder:
        for i, batch in enumerate(batches):
            recorder.write_transitions(batch, log_time_ns=1_000 + i)
            recorder.flush()
    return batches


def seqs(records: list[mlog.Record]) -> list[int]:
    return [r.data["seq"] for r in records if r.kind == "transitions"]


# ---------------------------------------------------------------------------------------------------------


def test_round_trip_is_exact_and_in_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    batches = [make_batch(rng, size=16, seq=i, random_bits=True) for i in range(3)]
    with mlog.McapRecorder(tmp_path) as recorder:
        recorder.write_transitions(batches[0], log_time_ns=10)
        recorder.write_episode(make_episode(1, success=True), log_time_ns=11)
        recorder.write_transitions(batches[1], log_time_ns=12)
        recorder.write_episode(make_episode(2, success=False), log_time_ns=13)
        recorder.write_stats({"updates": 5, "loss": 0.5, "mean_q": float("nan"), "warm": True}, log_time_ns=14)
        recorder.write_transitions(batches[2], log_time_ns=15)
    assert recorder.stats.transitions == 48 and recorder.stats.episodes == 2 and recorder.stats.stats == 1

    report = mlog.ReadReport()
    records = list(mlog.iter_log(tmp_path, report=report))
    assert [r.kind for r in records] == ["transitions", "episode", "transitions", "episode", "stats",
                                         "transitions"]
    assert [r.log_time for r in records] == [10, 11, 12, 13, 14, 15]
    for record, batch in zip([r for r in records if r.kind == "transitions"], batches, strict=True):
        assert_batch_equal(record.data, batch)
    success, failure = records[1].data, records[3].data
    assert success == make_episode(1, success=True)
    assert np.isnan(failure["time_to_goal"])
    assert {k: v for k, v in failure.items() if k != "time_to_goal"} == {
        k: v for k, v in make_episode(2, success=False).items() if k != "time_to_goal"}
    stats = records[4].data
    assert stats["updates"] == 5 and stats["loss"] == 0.5 and stats["warm"] is True and np.isnan(stats["mean_q"])
    assert report.clean and report.finalized == [tmp_path / "log-0000.mcap"]
    assert report.records == 6 and report.messages == 48 + 3

    for got, want in zip(mlog.iter_transitions(tmp_path / "log-0000.mcap"), batches, strict=True):
        assert_batch_equal(got, want)


def test_file_is_indexed_json_with_schemas_foxglove_parses(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    with mlog.McapRecorder(tmp_path) as recorder:
        recorder.write_transitions(make_batch(rng, size=2))
        recorder.write_episode(make_episode(1, success=True))
        recorder.write_episode(make_episode(2, success=False))
        recorder.write_stats({"updates": 1, "loss": 0.25, "mean_q": float("nan")})
    with open(tmp_path / "log-0000.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.chunk_indexes
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        assert {c.topic for c in summary.channels.values()} == {"/transitions", "/episodes", "/stats"}
    assert assert_log_follows_its_schemas(tmp_path) == {"/transitions": 2, "/episodes": 2, "/stats": 1}


def test_the_log_schemas_are_the_wire_schemas() -> None:
    """One schema: the log writes exactly the wire's transition arrays (dtypes, row dimensions), batch
    scalars and episode fields (types, the one optional field), and a wire batch round-trips through it."""
    import dataclasses
    import typing

    from common import wire

    assert list(mlog.TRANSITION_FIELDS) == list(wire.ARRAY_FIELDS)
    for name, spec in wire.ARRAY_FIELDS.items():
        field = mlog.TRANSITION_FIELDS[name]
        assert (field.dtype, field.row_ndim, field.description) == (spec.dtype, len(spec.dims) - 1, spec.description)
    hints = typing.get_type_hints(wire.TransitionBatch)
    header = {f.name: hints[f.name] for f in dataclasses.fields(wire.TransitionBatch) if f.name not in wire.ARRAY_FIELDS}
    assert mlog.TRANSITION_METADATA == wire.TRANSITION_HEADER == header
    assert tuple(mlog.EPISODE_FIELDS) == wire.EPISODE_FIELDS and mlog.EPISODE_FIELDS == wire.EPISODE_TYPES
    transition = json.loads(mlog.transition_schema())
    assert set(transition["properties"]) == {*wire.TRANSITION_HEADER, "batch_row", "batch_size", *wire.ARRAY_FIELDS}
    episode = json.loads(mlog.episode_schema())
    assert list(episode["properties"]) == list(wire.EPISODE_FIELDS)
    assert set(episode["properties"]) - set(episode["required"]) == set(wire.EPISODE_OPTIONAL)
    # What the learner hands the recorder: a decoded wire batch, as a dict.
    batch = wire.synthetic_transitions(np.random.default_rng(0), batch=3)
    rows = mlog.transition_rows(vars(batch))
    assert len(rows) == 3 and json.loads(rows[2])["batch_row"] == 2


def assert_log_follows_its_schemas(source: Path) -> dict[str, int]:
    """Every message of every file of a log validates against its channel's own JSON Schema, and every
    schema is one Foxglove parses; returns the message count per topic."""
    import jsonschema

    counts: dict[str, int] = {}
    for path in mlog.log_files(source):
        with open(path, "rb") as f:
            validators: dict[int, Any] = {}
            for schema, channel, message in make_reader(f).iter_messages():
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                if schema.id not in validators:
                    document = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(document)
                    assert_foxglove_parses(document)
                    validators[schema.id] = jsonschema.Draft202012Validator(document)
                value = json.loads(message.data)  # standard JSON: no NaN tokens
                error = next(validators[schema.id].iter_errors(value), None)
                assert error is None, f"{path} {channel.topic} #{message.sequence}: {error.message}"
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def assert_foxglove_parses(schema: dict[str, Any], where: str = "$") -> None:
    """The subset of JSON Schema that Foxglove's (and Lichtblick's) parser accepts: an object whose every
    property has one primitive, object or array type, arrays holding primitives or objects (no arrays of
    arrays, no type lists, no null)."""
    primitives = {"boolean", "string", "number", "integer"}
    assert schema.get("type") == "object", where
    for name, field in schema["properties"].items():
        kind = field.get("type")
        assert kind in primitives | {"object", "array"}, f"{where}.{name}: {kind!r}"
        if kind == "object":
            assert_foxglove_parses(field, f"{where}.{name}")
        if kind == "array":
            item = field["items"]
            assert item.get("type") in primitives | {"object"}, f"{where}.{name}[]: {item.get('type')!r}"
            if item["type"] == "object":
                assert_foxglove_parses(item, f"{where}.{name}[]")


def test_rotation_splits_by_size_and_the_union_reads_back_in_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    batches = [make_batch(rng, size=4, seq=i) for i in range(16)]
    with mlog.McapRecorder(tmp_path, chunk_size=16 * 1024, max_bytes=48 * 1024) as recorder:
        for batch in batches:
            recorder.write_transitions(batch)
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3 and recorder.paths == files
    assert [f.name for f in files] == [f"log-{i:04d}.mcap" for i in range(len(files))]

    report = mlog.ReadReport()
    got = list(mlog.iter_transitions(tmp_path, report=report))
    assert report.clean and report.finalized == files and report.partial_batches == 0
    assert len(got) == len(batches)
    for g, b in zip(got, batches, strict=True):
        assert_batch_equal(g, b)
    per_file = [len(list(mlog.iter_transitions(f))) for f in files]
    assert sum(per_file) == len(batches) and all(per_file)  # a batch lives in exactly one file

    # A second recorder in the same directory (a resumed run) continues the numbering.
    with mlog.McapRecorder(tmp_path) as again:
        again.write_transitions(make_batch(rng, seq=99))
    assert again.paths == [tmp_path / f"log-{len(files):04d}.mcap"]
    assert [b["seq"] for b in mlog.iter_transitions(tmp_path)] == [*range(16), 99]


def test_closed_recorder_refuses_writes_and_close_is_idempotent(tmp_path: Path) -> None:
    recorder = mlog.McapRecorder(tmp_path)
    recorder.write_transitions(make_batch(np.random.default_rng(3)))
    recorder.close()
    recorder.close()
    with pytest.raises(mlog.RecorderClosedError):
        recorder.write_transitions(make_batch(np.random.default_rng(3)))
    with pytest.raises(mlog.RecorderClosedError):
        recorder.write_episode(make_episode(1, True))
    assert len(list(mlog.iter_transitions(tmp_path))) == 1


@pytest.mark.parametrize(("change", "message"), [
    (lambda b: b.pop("reward"), "lacks reward"),
    (lambda b: b.update(obs=b["obs"].astype(np.float64)), "'obs' has dtype float64"),
    (lambda b: b.update(action=b["action"].astype(np.float32)), "'action' has dtype float32"),
    (lambda b: b.update(next_obs=b["next_obs"][:, :5]), "'next_obs' has shape"),
    (lambda b: b.update(pad_mask=b["pad_mask"][:, :2]), "'pad_mask' has shape"),
    (lambda b: b.update(priority=b["priority"][:3]), "disagree on the batch size"),
    (lambda b: b.update(obs=b["obs"][:, :, :0]), "non-empty"),
    (lambda b: b.update(seq="7"), "'seq' must be int"),
    (lambda b: b.update(policy_version=True), "'policy_version' must be int"),
])
def test_bad_batches_raise_clear_errors_and_write_nothing(tmp_path: Path, change: Any, message: str) -> None:
    rng = np.random.default_rng(4)
    bad = make_batch(rng)
    change(bad)
    with mlog.McapRecorder(tmp_path) as recorder:
        with pytest.raises(ValueError, match=message):
            recorder.write_transitions(bad)
        good = make_batch(rng, seq=1)
        # Safe casts are accepted: bool masks to uint8, int32 actions to int64.
        good["obs_mask"] = good["obs_mask"].astype(bool)
        good["action"] = good["action"].astype(np.int32)
        recorder.write_transitions(good)
    (got,) = mlog.iter_transitions(tmp_path)
    assert_batch_equal(got, {**good, "obs_mask": good["obs_mask"].astype(np.uint8),
                             "action": good["action"].astype(np.int64)})


@pytest.mark.parametrize(("summary", "message"), [
    ({k: v for k, v in make_episode(1, True).items() if k != "steps"}, "lacks steps"),
    ({**make_episode(1, True), "success": "yes"}, "'success'"),
    ({**make_episode(1, True), "episode": 1.5}, "'episode'"),
    ({**make_episode(1, True), "extra": [1, 2]}, "extra keys must be scalars"),
    ({**make_episode(1, True), "map_seed": 2**70}, "cannot be written as JSON"),
    ({**make_episode(1, True), "exposure": float("inf")}, "'exposure': must be finite"),
])
def test_bad_episodes_raise_clear_errors(tmp_path: Path, summary: dict[str, Any], message: str) -> None:
    with mlog.McapRecorder(tmp_path) as recorder:
        with pytest.raises(ValueError, match=message):
            recorder.write_episode(summary)
        with pytest.raises(ValueError, match="numbers, booleans or strings"):
            recorder.write_stats({"loss": [0.5]})
        with pytest.raises(ValueError, match="log_time_ns"):
            recorder.write_stats({"loss": 0.5}, log_time_ns=-1)
    assert list(mlog.iter_log(tmp_path)) == []


def test_a_full_queue_blocks_instead_of_dropping(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    batches = [make_batch(rng, size=8, seq=i) for i in range(24)]
    with mlog.McapRecorder(tmp_path, queue_size=1) as recorder:
        for batch in batches:
            recorder.write_transitions(batch)
    assert [b["seq"] for b in mlog.iter_transitions(tmp_path)] == list(range(24))


def test_flush_makes_data_readable_while_the_file_is_open(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    with mlog.McapRecorder(tmp_path, flush_interval=3600) as recorder:
        recorder.write_transitions(make_batch(rng, seq=0))
        recorder.write_episode(make_episode(1, True))
        recorder.flush()
        report = mlog.ReadReport()
        records = list(mlog.iter_log(tmp_path, report=report))
        assert [r.kind for r in records] == ["transitions", "episode"]
        assert report.unfinalized == [tmp_path / "log-0000.mcap"] and report.bytes_unreadable == 0
    report = mlog.ReadReport()
    assert len(list(mlog.iter_log(tmp_path, report=report))) == 2 and report.clean


def test_a_failing_writer_thread_is_reported_and_leaves_a_readable_file(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    recorder = mlog.McapRecorder(tmp_path, chunk_size=8 * 1024, max_bytes=16 * 1024)
    (tmp_path / "log-0001.mcap").write_bytes(b"someone else's file")  # the rotation target is taken
    with pytest.raises(mlog.LogError, match="writer thread failed"):
        for i in range(50):
            recorder.write_transitions(make_batch(rng, seq=i))
            recorder.flush()
    with pytest.raises(mlog.LogError):
        recorder.close()
    assert (tmp_path / "log-0001.mcap").read_bytes() == b"someone else's file"
    assert seqs(list(mlog.iter_log(tmp_path / "log-0000.mcap")))[:1] == [0]


def test_a_cut_file_reads_exactly_its_complete_chunks(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    batches = write_flushed_batches(tmp_path / "run", 5, rng)
    path = tmp_path / "run" / "log-0000.mcap"
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes)
    assert len(chunks) == len(batches)  # one chunk per flushed batch
    for start, end in chunks:
        # (cut, bytes that must be unreadable): the chunk complete (a record boundary), cut 1 byte short,
        # and cut 5 bytes into the message index record that follows it.
        for cut, unreadable in ((end, 0), (end - 1, end - 1 - start), (end + 5, 5)):
            cut_path = tmp_path / f"cut-{cut}.mcap"
            cut_path.write_bytes(data[:cut])
            report = mlog.ReadReport()
            got = list(mlog.iter_transitions(cut_path, report=report))
            complete = sum(e <= cut for _, e in chunks)
            assert len(got) == complete, cut
            for g, b in zip(got, batches, strict=False):
                assert_batch_equal(g, b)
            assert report.unfinalized == [cut_path] and report.partial_batches == 0
            assert (report.bytes_total, report.bytes_unreadable) == (cut, unreadable), cut


def test_a_corrupt_chunk_is_skipped_and_reading_goes_on(tmp_path: Path) -> None:
    rng = np.random.default_rng(13)
    batches = write_flushed_batches(tmp_path / "run", 3, rng)
    path = tmp_path / "run" / "log-0000.mcap"
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(path.read_bytes())
    data[first.chunk_start_offset + first.chunk_length // 2] ^= 0xFF  # inside the chunk that defines the channels
    path.write_bytes(bytes(data))
    report = mlog.ReadReport()
    got = list(mlog.iter_transitions(path, report=report))
    assert report.corrupt_records == 1 and report.bytes_unreadable == first.chunk_length
    assert len(got) == 2  # the summary's copy of the channels decodes the later chunks
    for g, b in zip(got, batches[1:], strict=True):
        assert_batch_equal(g, b)


def test_recover_rewrites_a_cut_file_as_a_clean_one(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    write_flushed_batches(tmp_path / "run", 4, rng)
    data = (tmp_path / "run" / "log-0000.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 3 // 4])
    dst = tmp_path / "clean.mcap"
    report = mlog.recover(cut, dst)
    assert report.bytes_unreadable > 0 and report.records == report.messages > 0
    with open(dst, "rb") as f:
        assert make_reader(f).get_summary() is not None
    clean = mlog.ReadReport()
    recovered = list(mlog.iter_log(dst, report=clean))
    original = list(mlog.iter_log(cut))
    assert clean.clean and len(recovered) == len(original) > 0
    for a, b in zip(recovered, original, strict=True):
        assert a.kind == b.kind and a.log_time == b.log_time
        assert_batch_equal(a.data, b.data)

    with pytest.raises(mlog.LogError, match="exists"):
        mlog.recover(cut, dst)
    mlog.recover(dst, dst, overwrite=True)  # in place, atomically
    assert len(list(mlog.iter_log(dst))) == len(original)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"definitely not mcap" * 10)
    with pytest.raises(mlog.LogError, match="not an MCAP file"):
        mlog.recover(garbage, tmp_path / "out.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clean.mcap", "cut.mcap", "garbage.mcap", "run"]


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    run = tmp_path_factory.mktemp("small")
    rng = np.random.default_rng(10)
    with mlog.McapRecorder(run) as recorder:
        for i in range(3):
            recorder.write_transitions(make_batch(rng, size=2, seq=i))
            recorder.write_episode(make_episode(i, i % 2 == 0))
            recorder.flush()
    return (run / "log-0000.mcap").read_bytes()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0, 1), flips=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 255)), max_size=4))
def test_damaged_files_never_crash_the_reader_recover_or_cli(small_log: bytes, cut: float,
                                                              flips: list[tuple[float, int]]) -> None:
    data = bytearray(small_log[: int(len(small_log) * cut)])
    for where, xor in flips:
        if data:
            data[int(where * (len(data) - 1))] ^= xor
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "damaged.mcap"
        path.write_bytes(bytes(data))
        try:
            report = mlog.ReadReport()
            records = list(mlog.iter_log(path, report=report))
            assert report.records == len(records)
        except mlog.LogError as exc:
            assert "not an MCAP file" in str(exc)  # only a damaged magic makes it unreadable
        try:
            mlog.recover(path, Path(tmp) / "out.mcap")
        except mlog.LogError as exc:
            assert "not an MCAP file" in str(exc)
        assert mlog.main(["info", str(path)]) in (0, 1)


def test_cli_info_recover_and_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(11)
    write_flushed_batches(tmp_path / "run", 3, rng)
    assert mlog.main(["info", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "log-0000.mcap" in out and "finalized" in out and "/transitions   9" in out

    data = (tmp_path / "run" / "log-0000.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    assert mlog.main(["info", str(tmp_path / "cut.mcap")]) == 0
    assert "NOT finalized" in capsys.readouterr().out
    assert mlog.main(["recover", str(tmp_path / "cut.mcap"), str(tmp_path / "fixed.mcap")]) == 0
    assert "wrote" in capsys.readouterr().out
    assert mlog.main(["recover", str(tmp_path / "cut.mcap"), str(tmp_path / "fixed.mcap")]) == 1
    assert "exists" in capsys.readouterr().err

    (tmp_path / "junk.mcap").write_bytes(b"\x00" * 100)
    for argv in (["info", str(tmp_path / "junk.mcap")], ["info", str(tmp_path / "missing")],
                 ["info", str(tmp_path / "empty_dir_that_is_not_there")]):
        assert mlog.main(argv) == 1
        assert capsys.readouterr().err.startswith("error: ")
    (tmp_path / "emptydir").mkdir()
    assert mlog.main(["info", str(tmp_path / "emptydir")]) == 1
    assert "no log-NNNN.mcap files" in capsys.readouterr().err

    # A run directory with one bad file: info reports it and goes on; the reader refuses before yielding.
    (tmp_path / "run" / "log-0001.mcap").write_bytes(b"garbage!" * 4)
    assert mlog.main(["info", str(tmp_path / "run")]) == 1
    captured = capsys.readouterr()
    assert "log-0001.mcap: not an MCAP file" in captured.err and "/transitions   9" in captured.out
    with pytest.raises(mlog.LogError, match="log-0001.mcap: not an MCAP file"):
        next(mlog.iter_log(tmp_path / "run"))


def info_states(*paths: Path, capsys: pytest.CaptureFixture[str]) -> list[str]:
    """The state `info` prints for each file, or its error line."""
    mlog.main(["info", *map(str, paths)])
    out, err = capsys.readouterr()
    return [line.split("  ", 2)[2] for line in out.splitlines() if ".mcap  " in line] + err.splitlines()


def test_info_reads_a_learner_run_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    write_flushed_batches(tmp_path / "run" / "log", 2, np.random.default_rng(13))  # where the learner writes
    assert info_states(tmp_path / "run", capsys=capsys) == ["finalized"]
    assert len(list(mlog.iter_log(tmp_path / "run"))) == 2


def test_info_checks_what_it_reads_so_a_changed_byte_is_never_finalized(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with mlog.McapRecorder(tmp_path / "run") as recorder:  # small messages, so a small file: flip it all
        for i in range(3):
            recorder.write_episode(make_episode(i, success=i > 0))
            recorder.flush()
    data = (tmp_path / "run" / "log-0000.mcap").read_bytes()
    assert info_states(tmp_path / "run", capsys=capsys) == ["finalized"]
    # Every region: header, chunks, message indexes, DataEnd, summary, footer, closing magic.
    for at in range(0, len(data), 3):
        path = tmp_path / f"flip-{at}.mcap"
        path.write_bytes(data[:at] + bytes([data[at] ^ 0x10]) + data[at + 1:])
        (state,) = info_states(path, capsys=capsys)
        assert state != "finalized", at
        path.unlink()


def test_info_tells_a_log_being_written_from_a_crashed_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with mlog.McapRecorder(tmp_path / "run") as recorder:
        recorder.write_transitions(make_batch(np.random.default_rng(15)))
        recorder.flush()
        (state,) = info_states(tmp_path / "run", capsys=capsys)
        assert state.startswith("being written") and "recover" not in state
        data = recorder.paths[0].read_bytes()
    (tmp_path / "crashed.mcap").write_bytes(data)  # what a killed writer leaves: no lock, no footer
    (state,) = info_states(tmp_path / "crashed.mcap", capsys=capsys)
    assert state.startswith("NOT finalized: its writer stopped") and "recover it" in state


def test_info_into_a_closed_pipe_ends_quietly(tmp_path: Path) -> None:
    """`python -m learner.log info RUN | head`: the reader goes away before the output is written."""
    write_flushed_batches(tmp_path / "run", 2, np.random.default_rng(16))
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run([sys.executable, "-m", "learner.log", "info", str(tmp_path / "run")],
                              stdout=write_end, stderr=subprocess.PIPE, text=True, cwd=REPO, timeout=60)
    finally:
        os.close(write_end)
    assert done.returncode == 1 and done.stderr == ""


def run_module(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "learner.log", *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=60)


def test_python_dash_m_entry_point(tmp_path: Path) -> None:
    write_flushed_batches(tmp_path / "run", 2, np.random.default_rng(12))
    done = run_module("info", str(tmp_path / "run"))
    assert done.returncode == 0 and "/transitions" in done.stdout
    (tmp_path / "junk.mcap").write_bytes(os.urandom(64))
    done = run_module("info", str(tmp_path / "junk.mcap"))
    assert done.returncode == 1 and "not an MCAP file" in done.stderr and "Traceback" not in done.stderr


# --- real processes and real signals -----------------------------------------------------------------------

WRITER = textwrap.dedent("""
    import signal, sys
    import numpy as np
    from learner.log import McapRecorder

    rng = np.random.default_rng(0)
    def batch(seq):
        f = lambda *s: rng.normal(size=s).astype(np.float32)
        m = lambda *s: rng.integers(0, 2, size=s).astype(np.uint8)
        return dict(obs=f(4, 9, 3, 16), obs_mask=m(4, 9), pad_mask=m(4, 3), action=np.arange(4), reward=f(4),
                    discount=f(4), next_obs=f(4, 9, 3, 16), next_obs_mask=m(4, 9), next_pad_mask=m(4, 3),
                    terminal=m(4), truncated=m(4), priority=f(4), actor="a", incarnation="i", seq=seq,
                    policy_version=0)

    # queue_size=1 keeps the writes blocked on the queue, so a signal lands inside one and close() must defer.
    recorder = McapRecorder(sys.argv[1], chunk_size=32 * 1024, queue_size=1)
    written = 0
    def on_sigterm(signum, frame):  # what the learner's handler does
        recorder.close()
        print(f"written {written}", flush=True)
        sys.exit(0)
    signal.signal(signal.SIGTERM, on_sigterm)
    while True:
        recorder.write_transitions(batch(written))
        written += 1
        if sys.argv[2] == "flush-each":
            recorder.flush()
            print(f"flushed {written}", flush=True)
        elif written == 20:
            recorder.flush()
            print("ready", flush=True)
""")


def start_writer(tmp_path: Path, mode: str) -> subprocess.Popen[str]:
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen([sys.executable, str(script), str(tmp_path / "run"), mode], stdout=subprocess.PIPE,
                            text=True, cwd=REPO, env=env)


def test_a_recorder_left_open_is_finalized_at_interpreter_exit(tmp_path: Path) -> None:
    script = WRITER.split("recorder = McapRecorder")[0] + textwrap.dedent("""
        recorder = McapRecorder(sys.argv[1])
        recorder.write_transitions(batch(0))
    """)
    (tmp_path / "forgetful.py").write_text(script)
    done = subprocess.run([sys.executable, str(tmp_path / "forgetful.py"), str(tmp_path / "run")], cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert done.returncode == 0
    report = mlog.ReadReport()
    assert len(list(mlog.iter_log(tmp_path / "run", report=report))) == 1 and report.clean


@pytest.mark.slow
def test_sigterm_handler_that_closes_finalizes_the_log(tmp_path: Path) -> None:
    child = start_writer(tmp_path, "ready")
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "ready"
        child.send_signal(signal.SIGTERM)
        out, _ = child.communicate(timeout=60)
    finally:
        child.kill()
    assert child.returncode == 0
    written = int(out.split()[-1])
    report = mlog.ReadReport()
    got = [b["seq"] for b in mlog.iter_transitions(tmp_path / "run", report=report)]
    # A SIGTERM inside a write lets that write finish first, so it may be recorded too.
    assert got == list(range(len(got))) and len(got) in (written, written + 1) and written >= 20
    assert report.clean and report.finalized == report.files
    for path in report.files:
        with open(path, "rb") as f:
            assert make_reader(f).get_summary() is not None


@pytest.mark.slow
def test_sigkill_leaves_a_log_readable_to_its_last_chunk_and_recoverable(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    child = start_writer(tmp_path, "flush-each")
    try:
        assert child.stdout is not None
        flushed = 0
        while flushed < 6:
            flushed = int(child.stdout.readline().split()[-1])
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=60)
    finally:
        child.kill()
    (src,) = mlog.log_files(tmp_path / "run")
    report = mlog.ReadReport()
    got = list(mlog.iter_log(src, report=report))
    assert seqs(got) == list(range(len(got))) and len(got) >= flushed
    assert report.unfinalized == [src]
    assert mlog.main(["info", str(src)]) == 0  # the killed writer's lock is gone with it
    assert "NOT finalized: its writer stopped" in capsys.readouterr().out

    dst = tmp_path / "recovered.mcap"
    mlog.recover(src, dst)
    clean = mlog.ReadReport()
    recovered = list(mlog.iter_log(dst, report=clean))
    assert clean.clean and clean.finalized == [dst]
    assert len(recovered) == len(got)
    for a, b in zip(recovered, got, strict=True):
        assert_batch_equal(a.data, b.data)
