"""``python -m learner.log {info,recover}``: inspect and repair HAVEN's MCAP logs."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import os
import sys
from pathlib import Path

from learner.log.reader import ReadReport, _scan, log_files
from learner.log.recover import recover
from learner.log.schema import LogError

try:
    import fcntl
except ImportError:  # Windows: no advisory locks, so `info` cannot tell a live writer from a dead one
    fcntl = None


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
