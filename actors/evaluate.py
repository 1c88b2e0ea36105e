"""`python -m actors.evaluate`: the SPEC section 5 protocol, every method on the same seeds, side by side.

A work unit is (method, map seed, episode seed); every method runs the same units. Finished episodes are
appended to OUT/episodes-<method>.csv as they arrive, so an interrupted run resumes where it stopped (a rerun
skips completed units; a torn last line from a crash is dropped). Then the summary: means with 95 %
intervals (Wilson for rates; for the other metrics a bootstrap that resamples whole maps, because episodes
on one map are correlated), the paper's Table I beside ours, bar and scatter plots, and a gallery of
rendered episodes. See docs/evaluation.md.

    python -m actors.evaluate --methods pf-fov vfh dwa greedy --reduced --out docs/results/reduced
    python -m actors.evaluate --methods pf-fov haven --checkpoint haven=runs/a/checkpoint.pt --out runs/eval
"""

from __future__ import annotations

import ast
import copy
import csv
import dataclasses
import fcntl
import hashlib
import io
import json
import math
import multiprocessing as mp
import os
import re
import sys
import time
import traceback
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from actors.policies import LOW_LEVEL, METHODS, SUBGOAL, is_subgoal_policy, make_policy
from actors.policies.oracle import USES_SIMULATOR
from actors.rollout import policy_env, run_episode
from common.config import ConfigError, EnvConfig, parse_cli, to_dict
from common.runinfo import atomic_write_text, git_revision, write_run_record

REPO = Path(__file__).resolve().parents[1]
ORACLE = "oracle"
"""The reference method whose exposure every method's regret is measured against."""
FULL_MAPS = (0, 100)
FULL_EPISODES = 50
REDUCED_MAPS = (0, 10)
REDUCED_EPISODES = 5


@dataclasses.dataclass
class EvalConfig:
    """`python -m actors.evaluate`: run the SPEC section 5 protocol for several methods and summarize it."""

    methods: tuple[str, ...] = ()
    """Methods to evaluate (registry names, see actors/policies); empty = every registered method that
    builds without options (plus those given a --checkpoint)."""
    maps: tuple[int, int] = FULL_MAPS
    """Map seeds [start, stop): 0..99 are the evaluation maps, disjoint from every training seed."""
    episodes: int = FULL_EPISODES
    """Episodes per map; episode j uses seed episode_seed_base + j (enemy spawns and motion)."""
    episode_seed_base: int = 0
    """Seed of each map's first episode."""
    reduced: bool = False
    """Quick protocol for checks and CI: maps 0..9 x 5 episodes (replaces --maps and --episodes)."""
    workers: int = 2
    """Worker processes (spawned); 1 runs in this process."""
    out: str = "runs/eval"
    """Output directory: per-episode CSVs (the resume state), summary.{csv,md,tex}, plots, gallery/."""
    checkpoint: tuple[str, ...] = ()
    """Per-method checkpoints as METHOD=PATH, e.g. haven=runs/a/checkpoint.pt."""
    option: tuple[str, ...] = ()
    """Per-method constructor options as METHOD.KEY=VALUE (VALUE a Python literal, else a string)."""
    gallery_maps: tuple[int, ...] = (0, 1, 2)
    """Maps rendered once per method (episode seed episode_seed_base) into OUT/gallery/; empty = none."""
    gallery_video: bool = False
    """Also animate each gallery episode as OUT/gallery/<method>-map<m>.gif (about 20 s of CPU each)."""
    bootstrap_resamples: int = 2000
    """Bootstrap resamples (the non-rate metrics' intervals and the rates' map-resampling ones)."""
    bootstrap_seed: int = 0
    """Seed of the bootstrap, so a table regenerates exactly."""
    confidence: float = 0.95
    """Confidence level of every interval."""
    reference: str = "docs/results/table1.csv"
    """The paper's numbers (a copy of the SPEC's reference/table1.csv); a relative path is looked up in the
    working directory, then in the repository root."""
    progress: bool = True
    """Show a progress bar (episodes/s, ETA) on stderr."""
    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    """The environment every method runs in (evaluation defaults: 6 obstacles, 5 enemies)."""

    def map_seeds(self) -> range:
        return range(*(REDUCED_MAPS if self.reduced else self.maps))

    def episode_seeds(self) -> range:
        n = REDUCED_EPISODES if self.reduced else self.episodes
        return range(self.episode_seed_base, self.episode_seed_base + n)


# -- metrics and the paper's table -----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Metric:
    key: str
    label: str
    rate: bool
    fmt: str
    scale: float = 1.0
    paper_column: str = ""


METRICS = (
    Metric("success", "success", True, "{:.3f}", paper_column="success"),
    Metric("collision", "collision", True, "{:.3f}", paper_column="collision"),
    Metric("path_length", "path length (m)", False, "{:.1f}", paper_column="path_length_m"),
    Metric("time_to_goal", "time to goal (s)", False, "{:.1f}", paper_column="time_to_goal_s"),
    Metric("exposure", "exposure (s)", False, "{:.2f}", paper_column="exposure_s"),
    Metric("exposure_fraction", "exposure fraction (%)", False, "{:.1f}", scale=100.0),
    Metric("min_clearance", "min clearance (m)", False, "{:.2f}"),
)
"""What the summary reports, in SPEC section 5's order (time to goal over successful episodes only)."""

PAPER_NAMES = {
    "haven": "HAVEN",
    "haven-paper": "HAVEN",
    "haven-k1": "HAVEN memory-less (k=1)",
    "pf-fov": "Potential Fields + Predicted FoV Unions",
    "encomp": "EnCOMP",
    "lstm": "LSTM end-to-end",
    "lstm-mpc": "LSTM HL + MPC",
    "vfh": "VFH+",
    "greedy": "Visibility-Aware Greedy",
    "dwa": "DWA",
}
"""Our method names -> the rows of the paper's Table I (mppi is ours only; the default HAVEN and the paper's
configuration both stand beside the paper's HAVEN)."""

PAPER_SOURCE = "paper Table I"
AUTHORS_SOURCE = "authors' code on seeds 0-99"

ID_COLUMNS = ("method", "map_seed", "episode_seed")
METRIC_COLUMNS = (
    "success", "collision", "collision_steps", "path_length", "time_to_goal", "exposure", "exposure_fraction",
    "min_clearance", "steps",
)
TIMING_COLUMNS = ("wall_s", "cpu_s", "load1")
METHOD_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


Reference = dict[str, dict[str, dict[str, float]]]
"""Our method -> reference source -> metric key -> value."""


def load_reference(path: str | Path) -> Reference:
    """table1.csv -> {our method: {source: {column: value}}} for Table I and the authors' code on seeds 0-99.

    The authors' committed evaluation CSVs (2 to 20 episodes for several methods) are left out. A missing
    file gives an empty mapping (the summary then has no paper columns), never an error.
    """
    path = Path(path)
    if not path.exists() and not path.is_absolute():
        path = REPO / path
    if not path.exists():
        return {}
    ours: dict[str, list[str]] = {}
    for name, paper in PAPER_NAMES.items():
        ours.setdefault(paper, []).append(name)
    out: Reference = {}
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            names = ours.get(row.get("method", ""), [])
            source = row.get("source", "")
            if not names:
                continue
            if source == PAPER_SOURCE:
                label = PAPER_SOURCE
            elif source.startswith("authors' code") and "seeds 0-99" in source:
                label = AUTHORS_SOURCE
            else:
                continue
            values = {}
            for m in METRICS:
                if m.paper_column:
                    try:
                        values[m.key] = float(row[m.paper_column])
                    except (KeyError, TypeError, ValueError):
                        values[m.key] = math.nan
            for name in names:
                out.setdefault(name, {})[label] = values
    return out


# -- statistics ------------------------------------------------------------------------------------------


def z_value(confidence: float) -> float:
    """Two-sided standard-normal quantile: 1.95996... for 0.95."""
    from statistics import NormalDist

    return NormalDist().inv_cdf(0.5 + confidence / 2)


def wilson_interval(successes: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate; (nan, nan) when n = 0."""
    if n <= 0:
        return math.nan, math.nan
    z = z_value(confidence)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def cluster_bootstrap_interval(
    values: np.ndarray, clusters: np.ndarray, resamples: int, seed: int, confidence: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of the finite `values`, resampling whole clusters (maps).

    Each resample draws as many clusters as there are, with replacement (numpy default_rng(seed).integers(0,
    n_clusters, (resamples, n_clusters)), clusters in sorted order), and takes the mean of the finite values
    of the episodes they hold. With a single cluster the episodes are resampled instead. (nan, nan) when no
    value is finite.
    """
    values = np.asarray(values, dtype=np.float64)
    clusters = np.asarray(clusters)
    finite = np.isfinite(values)
    if not finite.any():
        return math.nan, math.nan
    ids, inverse = np.unique(clusters, return_inverse=True)
    if len(ids) < 2:
        inverse, n_clusters = np.arange(len(values)), len(values)
    else:
        n_clusters = len(ids)
    sums = np.bincount(inverse, weights=np.where(finite, values, 0.0), minlength=n_clusters)
    counts = np.bincount(inverse, weights=finite.astype(np.float64), minlength=n_clusters)
    draws = np.random.default_rng(seed).integers(0, n_clusters, (resamples, n_clusters))
    total = counts[draws].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = sums[draws].sum(axis=1) / total
    means = means[total > 0]
    tail = (1 - confidence) / 2
    lo, hi = np.quantile(means, [tail, 1 - tail])
    return float(lo), float(hi)


@dataclasses.dataclass
class MetricSummary:
    mean: float
    lo: float
    hi: float
    n: int
    """Episodes the mean is over (successful ones for time to goal)."""
    cluster_lo: float = math.nan
    """Rates only: the map-resampling bootstrap interval, beside the SPEC's Wilson interval."""
    cluster_hi: float = math.nan


@dataclasses.dataclass
class MethodSummary:
    method: str
    episodes: int
    maps: int
    metrics: dict[str, MetricSummary]
    wall_s: float
    """Summed per-episode wall time in the worker processes (one core each)."""
    cpu_s: float
    """Summed per-episode CPU time of those processes: what a core free of other work would take."""
    steps: float
    """Summed low-level steps."""
    load1: float
    """Mean 1-minute load average of the machine at the ends of the episodes (timings mean little without it)."""

    @property
    def episodes_per_s(self) -> float:
        """Episodes per second of one worker process, wall clock."""
        return self.episodes / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def episodes_per_cpu_s(self) -> float:
        """Episodes per second of CPU time of one worker process."""
        return self.episodes / self.cpu_s if self.cpu_s > 0 else math.nan


def summarize(
    method: str, rows: Sequence[dict[str, Any]], resamples: int = 2000, seed: int = 0, confidence: float = 0.95
) -> MethodSummary:
    """Means and intervals of every METRICS entry over `rows` (one dict per episode, as in the CSVs)."""
    maps = np.array([int(r["map_seed"]) for r in rows])
    metrics = {}
    for m in METRICS:
        values = np.array([float(r[m.key]) for r in rows], dtype=np.float64)
        finite = np.isfinite(values)
        n = int(finite.sum())
        mean = float(values[finite].mean()) if n else math.nan
        if m.rate:
            lo, hi = wilson_interval(float(values[finite].sum()), n, confidence)
            c_lo, c_hi = cluster_bootstrap_interval(values, maps, resamples, seed, confidence)
            metrics[m.key] = MetricSummary(mean, lo, hi, n, c_lo, c_hi)
        else:
            lo, hi = cluster_bootstrap_interval(values, maps, resamples, seed, confidence)
            metrics[m.key] = MetricSummary(mean, lo, hi, n)
    wall, cpu = (sum(float(r.get(key, math.nan)) for r in rows) for key in ("wall_s", "cpu_s"))
    steps = sum(float(r["steps"]) for r in rows)
    load = np.array([float(r.get("load1", math.nan)) for r in rows])
    load1 = float(load[np.isfinite(load)].mean()) if np.isfinite(load).any() else math.nan
    return MethodSummary(method, len(rows), len(set(maps.tolist())), metrics, wall, cpu, steps, load1)


# -- the per-method results files ------------------------------------------------------------------------


@dataclasses.dataclass
class LoadedRows:
    rows: list[dict[str, Any]]
    torn: int = 0
    """A last line cut short by a crash (0 or 1)."""
    malformed: int = 0
    """Complete lines that did not parse (wrong fields, non-numbers, another method)."""
    duplicates: int = 0
    """Later rows of a unit already present (the first is kept)."""


class ResultsFileError(ValueError):
    """A results file that cannot be resumed from (e.g. its header is not ours)."""


def _parse_row(raw: dict[str, str], method: str) -> dict[str, Any] | None:
    if raw.get("method") != method or None in raw:
        return None
    try:
        row: dict[str, Any] = {"method": method, "map_seed": int(raw["map_seed"]), "episode_seed": int(raw["episode_seed"])}
        for key, value in raw.items():
            if key not in ID_COLUMNS:
                row[key] = float(value)
    except (KeyError, TypeError, ValueError):
        return None
    return row


def load_rows(path: str | Path, method: str) -> LoadedRows:
    """Read a method's results file, dropping (and counting) a torn last line, malformed rows and duplicates.

    When anything was dropped the file is rewritten (atomically) with the rows kept, so that appending to
    it goes on from a clean line end.
    """
    path = Path(path)
    if not path.exists():
        return LoadedRows([])
    text = path.read_text(errors="replace")
    torn = 0
    if text and not text.endswith("\n"):
        torn, text = 1, text[: text.rfind("\n") + 1]
    lines = io.StringIO(text, newline="")
    reader = csv.DictReader(lines)
    header = reader.fieldnames or []
    if not text:
        if torn:
            path.unlink()
        return LoadedRows([], torn=torn)
    missing = [c for c in (*ID_COLUMNS, *METRIC_COLUMNS) if c not in header]
    if missing:
        raise ResultsFileError(f"{path} is not an evaluation results file (no column {', '.join(missing)}); move it away")
    out = LoadedRows([], torn=torn)
    seen: set[tuple[int, int]] = set()
    for raw in reader:
        row = _parse_row(raw, method)
        if row is None:
            out.malformed += 1
            continue
        unit = (row["map_seed"], row["episode_seed"])
        if unit in seen:
            out.duplicates += 1
            continue
        seen.add(unit)
        out.rows.append(row)
    if out.torn or out.malformed or out.duplicates:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, header, lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: _cell(v) for k, v in row.items()} for row in out.rows)
        atomic_write_text(path, buf.getvalue())
    return out


def _cell(value: Any) -> str:
    return repr(float(value)) if isinstance(value, float) else str(value)


class ResultsWriter:
    """Appends rows to a method's results file, one flushed line per finished episode."""

    def __init__(self, path: Path):
        self.path = path
        self.file = None
        self.writer: csv.DictWriter | None = None

    def append(self, row: dict[str, Any]) -> None:
        if self.writer is None:
            header = self._existing_header()
            new = header is None
            if new:
                extras = sorted(k for k in row if k not in (*ID_COLUMNS, *METRIC_COLUMNS, *TIMING_COLUMNS))
                header = [*ID_COLUMNS, *METRIC_COLUMNS, *extras, *TIMING_COLUMNS]
            self.file = self.path.open("a", newline="")
            self.writer = csv.DictWriter(self.file, header, extrasaction="ignore", restval="nan", lineterminator="\n")
            if new:
                self.writer.writeheader()
        self.writer.writerow({k: _cell(v) for k, v in row.items()})
        self.file.flush()

    def _existing_header(self) -> list[str] | None:
        if not self.path.exists() or self.path.stat().st_size == 0:
            return None
        with self.path.open(newline="") as f:
            return next(csv.reader(f))

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


# -- methods and the workers that run them ---------------------------------------------------------------


@dataclasses.dataclass
class MethodSpec:
    """Everything a worker needs to build and run one method; `fingerprint` identifies its results."""

    name: str
    kwargs: dict[str, Any]
    subgoal: bool
    env: EnvConfig
    fingerprint: str
    description: dict[str, Any]


def _literal(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def parse_method_options(cfg: EvalConfig) -> dict[str, dict[str, Any]]:
    """--checkpoint METHOD=PATH and --option METHOD.KEY=VALUE -> constructor kwargs per method."""
    kwargs: dict[str, dict[str, Any]] = {}
    for item in cfg.checkpoint:
        method, eq, path = item.partition("=")
        if not eq or not method or not path:
            raise ConfigError(f"--checkpoint takes METHOD=PATH, got {item!r}")
        kwargs.setdefault(method, {})["checkpoint"] = path
    for item in cfg.option:
        target, eq, value = item.partition("=")
        method, dot, key = target.partition(".")
        if not eq or not dot or not method or not key.isidentifier():
            raise ConfigError(f"--option takes METHOD.KEY=VALUE, got {item!r}")
        kwargs.setdefault(method, {})[key] = _literal(value)
    return kwargs


def build_methods(cfg: EvalConfig) -> tuple[list[MethodSpec], dict[str, Any], list[str]]:
    """Validate the methods and build each policy once here (a bad name or checkpoint fails before any work).

    Returns the specs, the built policies by name and notes on registered methods skipped by default.
    """
    options = parse_method_options(cfg)
    names = list(cfg.methods)
    explicit = bool(names)
    if not explicit:
        names = [m for m in METHODS if m in LOW_LEVEL or m in options]
    for name in names:
        if name not in LOW_LEVEL and name not in SUBGOAL:
            raise ConfigError(f"unknown method {name!r}; known: {', '.join(METHODS)}")
        if not METHOD_NAME.match(name):
            raise ConfigError(f"method name {name!r} cannot name a results file")
    if len(set(names)) != len(names):
        raise ConfigError(f"a method is listed twice: {', '.join(names)}")
    for name in options:
        if name not in names:
            raise ConfigError(f"--checkpoint/--option given for {name!r}, which is not evaluated ({', '.join(names)})")
    specs, policies, skipped = [], {}, []
    for name in names:
        kwargs = options.get(name, {})
        try:
            policy = make_policy(name, **kwargs)
        except (ImportError, ValueError, TypeError, OSError) as exc:
            if explicit:
                raise ConfigError(f"cannot build method {name!r}: {type(exc).__name__}: {exc}") from None
            skipped.append(f"{name} ({type(exc).__name__}: {exc})")
            continue
        subgoal = is_subgoal_policy(name)
        env = policy_env(policy, cfg.env) if subgoal else cfg.env
        described = {k: (f"{v} (sha256 {_file_sha256(v)})" if k == "checkpoint" else v) for k, v in kwargs.items()}
        # What the results depend on: a low-level method sees only the world of the env config.
        env_part = to_dict(env) if subgoal else {"world": to_dict(env.world)}
        description = {"method": name, "kwargs": described, "env": env_part}
        fingerprint = hashlib.sha256(json.dumps(description, sort_keys=True, default=repr).encode()).hexdigest()
        specs.append(MethodSpec(name, kwargs, subgoal, env, fingerprint, description))
        policies[name] = policy
    if not specs:
        raise ConfigError("no method to evaluate" + (f"; skipped: {'; '.join(skipped)}" if skipped else ""))
    return specs, policies, skipped


@dataclasses.dataclass(frozen=True)
class Task:
    method: str
    map_seed: int
    episode_seed: int
    render: str = ""
    """Also write a PNG of the episode here (a gallery task)."""
    video: str = ""
    """... and an animated GIF here (a gallery task with --gallery-video)."""


Outcome = tuple[Task, dict[str, Any] | None, str]
"""A finished task: the metrics row, or None and the error's traceback."""


class Runner:
    """Runs tasks of several methods in one process; each method's policy is built once and copied per
    episode, so an episode's result never depends on what ran before it in the same process."""

    def __init__(self, specs: Sequence[MethodSpec], policies: dict[str, Any] | None = None):
        self.specs = {s.name: s for s in specs}
        policies = policies or {}
        self.policies = {s.name: policies[s.name] if s.name in policies else make_policy(s.name, **s.kwargs) for s in specs}
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(1)

    def run(self, task: Task) -> Outcome:
        """(task, metrics row or None, error text); a failing episode is reported, not raised."""
        spec = self.specs[task.method]
        try:
            policy = copy.deepcopy(self.policies[task.method])
            # Pictures are written under a temporary name and renamed: a crash never leaves half a file.
            temporary = {
                final: Path(final).with_name(f".{Path(final).stem}.tmp{Path(final).suffix}")
                for final in (task.render, task.video) if final
            }  # fmt: skip
            start, cpu_start = time.perf_counter(), time.process_time()
            metrics = run_episode(
                policy, spec.subgoal, spec.env, task.map_seed, task.episode_seed,
                temporary.get(task.render), temporary.get(task.video),
            )  # fmt: skip
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
            for final, tmp in temporary.items():
                os.replace(tmp, final)
        except Exception:  # one broken episode must not end the protocol; it is logged and retried on rerun
            return task, None, traceback.format_exc()
        row = {"method": task.method, "map_seed": task.map_seed, "episode_seed": task.episode_seed, **metrics}
        row.update(wall_s=wall, cpu_s=cpu, load1=os.getloadavg()[0])
        return task, row, ""


_WORKER: Runner | None = None
_WORKER_ERROR = ""


def _init_worker(specs: list[MethodSpec]) -> None:
    # A raising Pool initializer makes the pool respawn workers forever; keep the error for the tasks instead.
    global _WORKER, _WORKER_ERROR
    try:
        _WORKER = Runner(specs)
    except Exception:
        _WORKER_ERROR = "worker could not build the policies:\n" + traceback.format_exc()


def _run_in_worker(task: Task) -> Outcome:
    if _WORKER is None:
        return task, None, _WORKER_ERROR
    return _WORKER.run(task)


def _run_tasks(specs: list[MethodSpec], policies: dict[str, Any], tasks: list[Task], workers: int) -> Iterator[Outcome]:
    if not tasks:
        return
    if workers <= 1 or len(tasks) == 1:
        runner = Runner(specs, policies)
        for task in tasks:
            yield runner.run(task)
        return
    ctx = mp.get_context("spawn")
    with ctx.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=(specs,)) as pool:
        yield from pool.imap_unordered(_run_in_worker, tasks, chunksize=1)


class _Progress:
    """A rich progress bar with episodes/s and ETA; plain lines every 30 s when stderr is not a terminal."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.done, self.start, self.last_line = total, 0, time.perf_counter(), time.perf_counter()
        self.bar = None
        self.plain = False
        if not enabled or total == 0:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        console = Console(stderr=True)
        if not console.is_terminal:
            self.plain = True
            return
        self.bar = Progress(
            TextColumn("evaluating"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console,
        )
        self.bar.start()
        self.task = self.bar.add_task("evaluating", total=total, rate="")

    def advance(self) -> None:
        self.done += 1
        now = time.perf_counter()
        rate = self.done / max(now - self.start, 1e-9)
        if self.bar is not None:
            self.bar.update(self.task, advance=1, rate=f"{rate:.1f} ep/s")
        elif self.plain and (now - self.last_line > 30 or self.done == self.total):
            self.last_line = now
            eta = (self.total - self.done) / rate
            print(f"evaluating: {self.done}/{self.total}, {rate:.1f} ep/s, ETA {eta:.0f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


# -- the whole protocol ----------------------------------------------------------------------------------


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


def _differences(recorded: Any, now: Any, path: str = "") -> list[str]:
    """The fields where two method descriptions differ, as 'path: recorded -> now' (dicts walked into).
    Only the fields of `now` count: a recorded field the method no longer depends on (the candidates of a
    low-level method's env, say) is not part of its configuration."""
    if isinstance(recorded, dict) and isinstance(now, dict):
        return [d for key in sorted(now, key=str)
                for d in _differences(recorded.get(key), now.get(key), f"{path}.{key}" if path else str(key))]  # fmt: skip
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
    progress = _Progress(len(tasks) + len(renders), cfg.progress)
    start = time.perf_counter()
    try:
        for task, row, error in _run_tasks(specs, policies, tasks + renders, cfg.workers):
            progress.advance()
            if error:
                failed[task.method] += 1
                with (out / f"errors-{task.method}.log").open("a") as log:
                    log.write(f"map {task.map_seed} episode {task.episode_seed}:\n{error}\n")
                continue
            if task.render:
                continue
            writers[task.method].append(row)
            loaded[task.method].rows.append(row)
            ran[task.method] += 1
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
            summaries.append(summarize(spec.name, rows, cfg.bootstrap_resamples, cfg.bootstrap_seed, cfg.confidence))
        d = loaded[spec.name]
        if d.torn or d.malformed or d.duplicates:
            notes.append(
                f"{spec.name}: dropped from the results file: {d.torn} torn last line, {d.malformed} malformed rows, "
                f"{d.duplicates} duplicates"
            )
    reference = load_reference(cfg.reference)
    if not reference:
        notes.append(f"no reference table at {cfg.reference}: the paper's numbers are not shown")
    kept = {spec.name: [r for r in loaded[spec.name].rows if (r["map_seed"], r["episode_seed"]) in unit_set] for spec in specs}
    regrets = regret_to_oracle(kept, cfg.bootstrap_resamples, cfg.bootstrap_seed, cfg.confidence)
    write_outputs(out, cfg, summaries, reference, notes, [s.name for s in specs], regrets)
    return EvalReport(summaries, ran, skipped, failed, loaded, wall, notes)


def regret_to_oracle(
    rows: dict[str, list[dict[str, Any]]], resamples: int, seed: int, confidence: float
) -> dict[str, MetricSummary]:
    """Each method's exposure minus the oracle's on the (map, episode) units both ran (SPEC section 8): the
    mean paired difference with a map-resampling bootstrap interval. Empty without an oracle."""
    if ORACLE not in rows:
        return {}
    bound = {(r["map_seed"], r["episode_seed"]): float(r["exposure"]) for r in rows[ORACLE]}
    out = {}
    for method, method_rows in rows.items():
        paired = [(r["map_seed"], float(r["exposure"]) - bound[(r["map_seed"], r["episode_seed"])])
                  for r in method_rows if method != ORACLE and (r["map_seed"], r["episode_seed"]) in bound]  # fmt: skip
        if paired:
            maps, diff = np.array([m for m, _ in paired]), np.array([d for _, d in paired])
            lo, hi = cluster_bootstrap_interval(diff, maps, resamples, seed, confidence)
            out[method] = MetricSummary(float(diff.mean()), lo, hi, len(diff))
    return out


def method_label(method: str) -> str:
    """A method's name in tables: the oracle says it is no deployable method."""
    return f"{method} ({USES_SIMULATOR})" if method == ORACLE else method


def validate(cfg: EvalConfig) -> None:
    """Reject impossible protocols with a clear message."""
    if cfg.reduced and (tuple(cfg.maps) != FULL_MAPS or cfg.episodes != FULL_EPISODES):
        raise ConfigError("--reduced sets the maps (0..9) and episodes (5) itself; do not combine it with --maps/--episodes")
    start, stop = cfg.maps
    if not 0 <= start < stop:
        raise ConfigError(f"--maps needs 0 <= START < STOP, got {cfg.maps}")
    if cfg.episodes < 1 or cfg.episode_seed_base < 0:
        raise ConfigError("--episodes must be >= 1 and --episode-seed-base >= 0")
    if cfg.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {cfg.workers}")
    if cfg.bootstrap_resamples < 1:
        raise ConfigError(f"--bootstrap-resamples must be >= 1, got {cfg.bootstrap_resamples}")
    if not 0 < cfg.confidence < 1:
        raise ConfigError(f"--confidence must be in (0, 1), got {cfg.confidence}")
    if any(m < 0 for m in cfg.gallery_maps):
        raise ConfigError(f"--gallery-maps must be seeds >= 0, got {cfg.gallery_maps}")


# -- outputs ---------------------------------------------------------------------------------------------


def _fmt(m: Metric, value: float) -> str:
    return "—" if not math.isfinite(value) else m.fmt.format(value * m.scale)


def _cell_ci(m: Metric, s: MetricSummary) -> str:
    if not math.isfinite(s.mean):
        return "—"
    return f"{_fmt(m, s.mean)} [{_fmt(m, s.lo)}, {_fmt(m, s.hi)}]"


def summary_csv(summaries: Iterable[MethodSummary]) -> str:
    buf = io.StringIO()
    header = ["method", "episodes", "maps"]
    for m in METRICS:
        header += [f"{m.key}_mean", f"{m.key}_lo", f"{m.key}_hi", f"{m.key}_n"]
        if m.rate:
            header += [f"{m.key}_cluster_lo", f"{m.key}_cluster_hi"]
    header += ["episodes_per_s", "episodes_per_cpu_s", "steps_per_s", "load1"]
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for s in summaries:
        row: list[Any] = [s.method, s.episodes, s.maps]
        for m in METRICS:
            ms = s.metrics[m.key]
            row += [ms.mean, ms.lo, ms.hi, ms.n]
            if m.rate:
                row += [ms.cluster_lo, ms.cluster_hi]
        row += [s.episodes_per_s, s.episodes_per_cpu_s, s.steps / s.wall_s if s.wall_s > 0 else math.nan, s.load1]
        writer.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def summary_markdown(
    cfg: EvalConfig,
    summaries: Sequence[MethodSummary],
    reference: Reference,
    notes: Sequence[str],
    methods: Sequence[str],
    regrets: dict[str, MetricSummary] | None = None,
) -> str:
    maps, eps = cfg.map_seeds(), cfg.episode_seeds()
    level = f"{cfg.confidence * 100:g} %"
    lines = [
        "# Evaluation summary",
        "",
        f"Protocol: map seeds {maps.start}..{maps.stop - 1} x episode seeds {eps.start}..{eps.stop - 1} "
        f"({len(maps) * len(eps)} episodes per method, the same for every method); code {git_revision()}. "
        f"Means with {level} intervals: Wilson for success and collision, a bootstrap resampling whole maps "
        f"({cfg.bootstrap_resamples} resamples, seed {cfg.bootstrap_seed}) for the rest. Time to goal is over "
        "successful episodes only. Generated by `actors/evaluate.py`; see docs/evaluation.md.",
        "",
        "| method | n | " + " | ".join(m.label for m in METRICS) + " |",
        "|---|---:|" + "---:|" * len(METRICS),
    ]
    for s in summaries:
        lines.append(
            f"| {method_label(s.method)} | {s.episodes} | " + " | ".join(_cell_ci(m, s.metrics[m.key]) for m in METRICS) + " |"
        )
    if regrets:
        lines += [
            "",
            "## Regret to the oracle",
            "",
            f"Exposure minus the oracle's ({USES_SIMULATOR}) on the same (map, episode) units, in s, with "
            f"{level} map-bootstrap intervals (SPEC section 8).",
            "",
            "| method | units | regret (s) |",
            "|---|---:|---:|",
        ]
        for method, r in regrets.items():
            lines.append(f"| {method} | {r.n} | {r.mean:.2f} [{r.lo:.2f}, {r.hi:.2f}] |")
    paper_metrics = [m for m in METRICS if m.paper_column]
    side = [s for s in summaries if s.method in reference]
    if side:
        lines += [
            "",
            "## Beside the paper",
            "",
            f"Ours (means of the table above), the paper's Table I, and the authors' public code run on seeds 0-99 "
            "(one episode per seed; their start, goal and per-method speed caps differ from ours, see "
            "SPEC reference/README.md).",
            "",
            "| method | source | " + " | ".join(m.label for m in paper_metrics) + " |",
            "|---|---|" + "---:|" * len(paper_metrics),
        ]
        for s in side:
            lines.append(f"| {s.method} | ours | " + " | ".join(_fmt(m, s.metrics[m.key].mean) for m in paper_metrics) + " |")
            for source in (PAPER_SOURCE, AUTHORS_SOURCE):
                if source in reference[s.method]:
                    vals = reference[s.method][source]
                    cells = " | ".join(_fmt(m, vals[m.key]) for m in paper_metrics)
                    lines.append(f"| {PAPER_NAMES[s.method]} | {source} | {cells} |")
    lines += [
        "",
        "## Speed",
        "",
        "Per worker process: episodes/s by the wall clock and by CPU time (what a core free of other work gives), "
        "low-level steps/s (wall), the projected time of the full protocol "
        f"({FULL_MAPS[1] * FULL_EPISODES} episodes) on {cfg.workers} workers from each rate, and the machine's mean "
        f"1-minute load average while the episodes ran ({os.cpu_count()} cores here; a load above the core count "
        "means other work slowed the wall-clock figures).",
        "",
        "| method | episodes/s (wall) | episodes/s (CPU) | steps/s (wall) | full protocol, wall (min) | full protocol, CPU (min) | load |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    full = FULL_MAPS[1] * FULL_EPISODES
    for s in summaries:
        wall_min, cpu_min = (full / (rate * cfg.workers) / 60 for rate in (s.episodes_per_s, s.episodes_per_cpu_s))
        lines.append(
            f"| {s.method} | {s.episodes_per_s:.1f} | {s.episodes_per_cpu_s:.1f} | {s.steps / s.wall_s:.0f} | "
            f"{wall_min:.1f} | {cpu_min:.1f} | {s.load1:.1f} |"
        )
    lines += ["", "Rate intervals from the map-resampling bootstrap (summary.csv also has them):", ""]
    for s in summaries:
        lines.append(
            f"- {s.method}: " + "; ".join(
                f"{m.label} [{_fmt(m, s.metrics[m.key].cluster_lo)}, {_fmt(m, s.metrics[m.key].cluster_hi)}]" for m in METRICS if m.rate
            )
        )
    if notes:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in notes]
    lines += ["", "## Plots", "", "![metrics](bars.png)", "", "![success vs exposure](scatter.png)"]
    gallery_methods = [m for m in methods if any((Path(cfg.out) / "gallery" / f"{m}-map{g}.png").exists() for g in cfg.gallery_maps)]
    if cfg.gallery_maps and gallery_methods:
        lines += [
            "",
            "## Gallery",
            "",
            f"Episode seed {cfg.episode_seed_base} on fixed maps; the trajectory is red where the agent is seen.",
            "",
            "| map | " + " | ".join(gallery_methods) + " |",
            "|---|" + "---|" * len(gallery_methods),
        ]
        for g in cfg.gallery_maps:
            lines.append(f"| {g} | " + " | ".join(f"![{m} map {g}](gallery/{m}-map{g}.png)" for m in gallery_methods) + " |")
        gifs = [(m, g) for g in cfg.gallery_maps for m in gallery_methods if (Path(cfg.out) / "gallery" / f"{m}-map{g}.gif").exists()]
        if gifs:
            lines += ["", "Animations (enemy cones over time; candidates and chosen subgoals of subgoal methods): "
                      + ", ".join(f"[{m} map {g}](gallery/{m}-map{g}.gif)" for m, g in gifs)]  # fmt: skip
    return "\n".join(lines) + "\n"


def _tex(text: str) -> str:
    return re.sub(r"([&%$#_{}])", r"\\\1", text).replace("~", r"\textasciitilde{}")


def summary_latex(summaries: Sequence[MethodSummary], reference: Reference, confidence: float) -> str:
    cols = "l" + "r" * (len(METRICS) + 1)
    head = " & ".join(["Method", "$n$", *(_tex(m.label) for m in METRICS)])
    lines = [
        "% Generated by actors/evaluate.py; needs \\usepackage{booktabs}.",
        "\\begin{table*}[t]",
        "\\centering",
        f"\\caption{{Evaluation: means with {confidence * 100:g}\\,\\% intervals (Wilson for rates, map bootstrap otherwise); "
        "below the rule, the paper's Table~I.}",
        f"\\begin{{tabular}}{{{cols}}}",
        "\\toprule",
        head + " \\\\",
        "\\midrule",
    ]
    for s in summaries:
        cells = []
        for m in METRICS:
            ms = s.metrics[m.key]
            ci = f"{{\\scriptsize [{_fmt(m, ms.lo)}, {_fmt(m, ms.hi)}]}}"
            cells.append(f"{_fmt(m, ms.mean)} {ci}" if math.isfinite(ms.mean) else "--")
        lines.append(" & ".join([_tex(method_label(s.method)), str(s.episodes), *cells]) + " \\\\")
    # One row per paper method, however many of ours stand beside it.
    paper = list({PAPER_NAMES[s.method]: s.method for s in summaries if PAPER_SOURCE in reference.get(s.method, {})}.values())
    if paper:
        lines.append("\\midrule")
        for name in paper:
            vals = reference[name][PAPER_SOURCE]
            cells = [_fmt(m, vals[m.key]) if m.paper_column else "--" for m in METRICS]
            lines.append(" & ".join([_tex(PAPER_NAMES[name]) + " (paper)", "", *[c.replace("—", "--") for c in cells]]) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}", "\\end{table*}"]
    return "\n".join(lines) + "\n"


def _save_figure(fig: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp)
    os.replace(tmp, path)


def plot_bars(summaries: Sequence[MethodSummary], reference: Reference, path: Path) -> None:
    """One panel per metric: our means with interval error bars, the paper's Table I as open diamonds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncols = 4
    nrows = math.ceil(len(METRICS) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4 * ncols, 3.2 * nrows), dpi=100, squeeze=False)
    names = [method_label(s.method) for s in summaries]
    x = np.arange(len(names))
    for ax, m in zip(axes.flat, METRICS, strict=False):
        mean = np.array([s.metrics[m.key].mean for s in summaries]) * m.scale
        lo = np.array([s.metrics[m.key].lo for s in summaries]) * m.scale
        hi = np.array([s.metrics[m.key].hi for s in summaries]) * m.scale
        err = np.nan_to_num(np.stack([mean - lo, hi - mean]), nan=0.0).clip(min=0)
        ax.bar(x, np.nan_to_num(mean), yerr=err, capsize=3, color="tab:blue", alpha=0.8, label="ours: mean, interval")
        if m.paper_column:
            paper = [reference.get(n, {}).get(PAPER_SOURCE, {}).get(m.key, math.nan) * m.scale for n in names]
            ax.scatter(x, paper, marker="D", facecolors="none", edgecolors="k", zorder=5, label="paper Table I")
        ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        ax.set_title(m.label, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    spare = list(axes.flat)[len(METRICS):]
    for ax in spare:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if handles:
        (spare[0] if spare else axes.flat[0]).legend(handles, labels, loc="center")
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)


def plot_scatter(summaries: Sequence[MethodSummary], reference: Reference, path: Path) -> None:
    """Success rate against exposure, one point per method with both intervals; the paper's as open markers."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5), dpi=100)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, s in enumerate(summaries):
        c = colors[i % len(colors)]
        sx, sy = s.metrics["exposure"], s.metrics["success"]
        xerr = np.nan_to_num([[sx.mean - sx.lo], [sx.hi - sx.mean]]).clip(min=0)
        yerr = np.nan_to_num([[sy.mean - sy.lo], [sy.hi - sy.mean]]).clip(min=0)
        ax.errorbar(sx.mean, sy.mean, xerr=xerr, yerr=yerr, fmt="o", color=c, capsize=3, label=method_label(s.method))
        paper = reference.get(s.method, {}).get(PAPER_SOURCE)
        if paper:
            ax.scatter(paper["exposure"], paper["success"], marker="D", facecolors="none", edgecolors=c)
            ax.annotate("paper", (paper["exposure"], paper["success"]), fontsize=7, color=c, xytext=(4, 4), textcoords="offset points")
    ax.set_xlabel("exposure (s)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("success vs exposure (ours: filled, paper Table I: open)", fontsize=10)
    fig.tight_layout()
    _save_figure(fig, path)
    plt.close(fig)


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


def main(argv: list[str] | None = None) -> int:
    """Command line: parse an EvalConfig, run, print the table; 2 on a bad configuration, 1 if episodes failed."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        cfg = parse_cli(EvalConfig, argv, __doc__)
        report = evaluate(cfg)
    except (ConfigError, ResultsFileError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished episodes are saved; rerun the same command to resume", file=sys.stderr)
        return 130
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


if __name__ == "__main__":
    # Through the package module, so spawned workers unpickle the same classes.
    from actors.evaluate import main as _main

    sys.exit(_main())
