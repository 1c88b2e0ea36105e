"""The whole protocol: resume from OUT's results files, run every missing unit, summarize, write the
outputs; and the command line (``python -m actors.evaluate``, ``python -m actors eval``)."""

from __future__ import annotations

import dataclasses
import fcntl
import importlib
import json
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from actors.evaluate.config import ORACLE, EvalConfig, validate
from actors.evaluate.plots import plot_bars, plot_scatter
from actors.evaluate.progress import Progress
from actors.evaluate.results import LoadedRows, ResultsFileError, ResultsWriter, load_rows
from actors.evaluate.stats import MethodSummary, MetricSummary, regret_to_oracle, summarize
from actors.evaluate.tables import Reference, load_reference, summary_csv, summary_latex, summary_markdown
from actors.evaluate.workers import MethodSpec, Task, build_methods, run_tasks
from common.config import ConfigError, parse_cli, to_dict
from common.interrupt import interrupts
from common.runinfo import atomic_write_text, git_revision, write_run_record

T = TypeVar("T")


@dataclasses.dataclass
class EvalReport:
    """What one `evaluate` call did and found."""

    summaries: list[MethodSummary]
    ran: dict[str, int]
    """Episodes run by this call, per method (0 everywhere on a rerun of a finished protocol)."""
    skipped: dict[str, int]
    """Units already in the results files, per method."""
    failed: dict[str, int]
    """Episodes that raised; logged to OUT/errors-<method>.log, not written, retried by a rerun."""
    dropped: dict[str, LoadedRows]
    """What loading each results file dropped (rows hold the kept ones)."""
    wall_s: float
    notes: list[str]


ADDED_FIELDS = {"preset": "default", "heading_spread": [], "feature_heading_spread": []}
"""Config fields added after results were recorded, with the value that reproduces those results: a record
without the field matches it (so older results directories still resume)."""


def _content(checkpoint: Any) -> Any:
    """The sha256 of a described checkpoint ('PATH (sha256 HEX)'), else the value itself."""
    found = re.search(r"\(sha256 (\w+)\)$", checkpoint) if isinstance(checkpoint, str) else None
    return found.group(1) if found else checkpoint


def _differences(recorded: Any, now: Any, path: str = "") -> list[str]:
    """The fields where two method descriptions differ, as 'path: recorded -> now' (dicts walked into).
    Only the fields of `now` count: a recorded field the method no longer depends on (the candidates of a
    low-level method's env, say) is not part of its configuration."""
    if isinstance(recorded, dict) and isinstance(now, dict):
        keys = [k for k in sorted(now, key=str) if k in recorded or k not in ADDED_FIELDS or ADDED_FIELDS[k] != now[k]]
        return [d for key in keys
                for d in _differences(recorded.get(key), now.get(key), f"{path}.{key}" if path else str(key))]  # fmt: skip
    if path.endswith("checkpoint"):  # a checkpoint is its content: the same file moved is the same method
        recorded, now = _content(recorded), _content(now)
    return [] if recorded == now else [f"{path or 'description'}: recorded {recorded!r}, now {now!r}"]


def _check_fingerprints(out: Path, specs: list[MethodSpec]) -> dict[str, Any]:
    """Refuse to mix a method's results across configurations; returns the updated OUT/methods.json record."""
    path = out / "methods.json"
    recorded = json.loads(path.read_text()) if path.exists() else {}
    revision = git_revision()
    for spec in specs:
        old = recorded.get(spec.name)
        changed = old is not None and _differences(
            old.get("description"), json.loads(json.dumps(spec.description, default=repr))
        )
        if changed:
            if (out / f"episodes-{spec.name}.csv").exists():
                raise ConfigError(
                    f"{out}/episodes-{spec.name}.csv was produced with another configuration of {spec.name} "
                    f"({'; '.join(changed)}); use another --out or delete that file"
                )
            for stale in (out / "gallery").glob(f"{spec.name}-map*.png"):
                stale.unlink()
        recorded[spec.name] = {"fingerprint": spec.fingerprint, "description": spec.description, "git_revision": revision}
    return recorded


def evaluate(cfg: EvalConfig) -> EvalReport:
    """Run every missing unit of the protocol (resuming from OUT's results files), then write the summary."""
    validate(cfg)
    specs, policies, skipped_methods = build_methods(cfg)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    # Lock the directory itself (no lock file left among the outputs) against a second run writing there.
    fd = os.open(out, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"another evaluation is writing to {out}") from None
        return _evaluate_locked(cfg, out, specs, policies, skipped_methods)
    finally:
        os.close(fd)


def _evaluate_locked(
    cfg: EvalConfig, out: Path, specs: list[MethodSpec], policies: dict[str, Any], skipped_methods: list[str]
) -> EvalReport:
    recorded = _check_fingerprints(out, specs)
    atomic_write_text(out / "methods.json", json.dumps(recorded, indent=2, sort_keys=True, default=repr))
    write_run_record(out, to_dict(cfg), "eval")
    units = [(m, e) for m in cfg.map_seeds() for e in cfg.episode_seeds()]
    loaded = {s.name: load_rows(out / f"episodes-{s.name}.csv", s.name) for s in specs}
    tasks, skipped = [], {}
    for spec in specs:
        done = {(r["map_seed"], r["episode_seed"]) for r in loaded[spec.name].rows}
        todo = [u for u in units if u not in done]
        skipped[spec.name] = len(units) - len(todo)
        tasks += [Task(spec.name, m, e) for m, e in todo]
    # Interleave methods so the ETA is representative from the start.
    tasks.sort(key=lambda t: (t.map_seed, t.episode_seed))
    gallery = out / "gallery"
    renders = [
        Task(s.name, m, cfg.episode_seed_base, str(gallery / f"{s.name}-map{m}.png"),
             str(gallery / f"{s.name}-map{m}.gif") if cfg.gallery_video else "")
        for s in specs
        for m in cfg.gallery_maps
        if not (gallery / f"{s.name}-map{m}.png").exists()
        or (cfg.gallery_video and not (gallery / f"{s.name}-map{m}.gif").exists())
    ]  # fmt: skip
    if renders:
        gallery.mkdir(exist_ok=True)
    writers = {s.name: ResultsWriter(out / f"episodes-{s.name}.csv") for s in specs}
    ran = {s.name: 0 for s in specs}
    failed = {s.name: 0 for s in specs}
    progress = Progress(len(tasks) + len(renders), cfg.progress)
    start = time.perf_counter()
    try:
        with interrupts() as interrupted:
            for task, row, error in run_tasks(specs, policies, tasks + renders, cfg.workers):
                progress.advance()
                if error:
                    failed[task.method] += 1
                    with (out / f"errors-{task.method}.log").open("a") as log:
                        log.write(f"map {task.map_seed} episode {task.episode_seed}:\n{error}\n")
                elif not task.render:
                    writers[task.method].append(row)
                    loaded[task.method].rows.append(row)
                    ran[task.method] += 1
                interrupted.check()  # after the row is kept; with one worker the episodes run in this process
    finally:
        progress.close()
        for w in writers.values():
            w.close()
    wall = time.perf_counter() - start
    unit_set = set(units)
    summaries = []
    notes = [f"skipped by default (cannot be built without options): {s}" for s in skipped_methods]
    for spec in specs:
        rows = [r for r in loaded[spec.name].rows if (r["map_seed"], r["episode_seed"]) in unit_set]
        rows.sort(key=lambda r: (r["map_seed"], r["episode_seed"]))
        if len(rows) < len(units):
            notes.append(
                f"{spec.name}: only {len(rows)} of {len(units)} episodes completed "
                f"({failed[spec.name]} raised, see errors-{spec.name}.log)"
            )
        if rows:
            summaries.append(summarize(spec.name, rows, cfg.bootstrap_resamples, cfg.bootstrap_seed, cfg.confidence,
                                       uses_simulator=spec.method == ORACLE))  # fmt: skip
        d = loaded[spec.name]
        if d.torn or d.malformed or d.duplicates:
            notes.append(
                f"{spec.name}: dropped from the results file: {d.torn} torn last line, {d.malformed} malformed rows, "
                f"{d.duplicates} duplicates"
            )
    preset = cfg.env.world.preset
    reference = load_reference(cfg.reference) if preset == "default" else {}
    if preset != "default":
        notes.append(f"world tier {preset!r}: the paper measured the default world only, so its numbers are not shown")
    elif not reference:
        notes.append(f"no reference table at {cfg.reference}: the paper's numbers are not shown")
    kept = {spec.name: [r for r in loaded[spec.name].rows if (r["map_seed"], r["episode_seed"]) in unit_set] for spec in specs}
    regrets = regret_to_oracle(kept, cfg.bootstrap_resamples, cfg.bootstrap_seed, cfg.confidence)
    write_outputs(out, cfg, summaries, reference, notes, [s.name for s in specs], regrets)
    return EvalReport(summaries, ran, skipped, failed, loaded, wall, notes)


def write_outputs(
    out: Path,
    cfg: EvalConfig,
    summaries: Sequence[MethodSummary],
    reference: Reference,
    notes: Sequence[str],
    methods: Sequence[str],
    regrets: dict[str, MetricSummary] | None = None,
) -> None:
    """summary.csv, summary.md, summary.tex, bars.png and scatter.png in `out`."""
    atomic_write_text(out / "summary.csv", summary_csv(summaries))
    atomic_write_text(out / "summary.md", summary_markdown(cfg, summaries, reference, notes, methods, regrets or {}))
    atomic_write_text(out / "summary.tex", summary_latex(summaries, reference, cfg.confidence))
    if summaries:
        plot_bars(summaries, reference, out / "bars.png")
        plot_scatter(summaries, reference, out / "scatter.png")


def _run_command(cls: type[T], argv: list[str] | None, description: str, run: Callable[[T], Any]) -> tuple[T, Any] | int:
    """Parse ``cls`` from ``argv`` and ``run`` it: (config, result), or the exit code after a one-line
    message: 2 on a bad configuration, 130 on Ctrl-C or SIGTERM (finished episodes are kept)."""
    # SIGTERM (a service manager's or a batch script's stop) ends the run as Ctrl-C does; by default it
    # would kill this process alone and leave the workers writing into a closed pipe.
    try:
        with interrupts():
            cfg = parse_cli(cls, sys.argv[1:] if argv is None else argv, description)
            return cfg, run(cfg)
    except (ConfigError, ResultsFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished episodes are saved; rerun the same command to resume", file=sys.stderr)
        return 130


def summary_command(cls: type[T], argv: list[str] | None, description: str, run: Callable[[T], str]) -> int:
    """The command line of a tool built on evaluations (actors.ablation, actors.tiers): parse ``cls``, let
    ``run`` evaluate and return the summary, write it to OUT/summary.md and print it; 2 on a bad
    configuration, 130 on Ctrl-C (finished episodes are kept)."""
    done = _run_command(cls, argv, description, run)
    if isinstance(done, int):
        return done
    cfg, text = done
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "summary.md", text)
    print(text)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: parse an EvalConfig, run, print the table; 2 on a bad configuration, 1 if episodes failed."""
    done = _run_command(EvalConfig, argv, importlib.import_module("actors.evaluate").__doc__, evaluate)
    if isinstance(done, int):
        return done
    cfg, report = done
    out = Path(cfg.out)
    ran = sum(report.ran.values())
    print((out / "summary.md").read_text().split("\n## ")[0].strip())
    print(
        f"\nran {ran} episodes in {report.wall_s:.1f} s ({ran / report.wall_s if report.wall_s > 0 and ran else 0:.1f} ep/s "
        f"on {cfg.workers} workers); {sum(report.skipped.values())} already done; outputs in {out}"
    )
    for note in report.notes:
        print(f"note: {note}")
    return 1 if any(report.failed.values()) else 0
