"""The statistics: what the summary reports per metric, the Wilson interval of a rate, the bootstrap that
resamples whole maps, a method's summary, and the regret to the oracle (see docs/evaluation.md)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from actors.evaluate.config import ORACLE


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
    uses_simulator: bool = False
    """The row is the oracle (under any label): a reference that reads the simulator, not a deployable method."""

    @property
    def episodes_per_s(self) -> float:
        """Episodes per second of one worker process, wall clock."""
        return self.episodes / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def episodes_per_cpu_s(self) -> float:
        """Episodes per second of CPU time of one worker process."""
        return self.episodes / self.cpu_s if self.cpu_s > 0 else math.nan


def summarize(
    method: str,
    rows: Sequence[dict[str, Any]],
    resamples: int = 2000,
    seed: int = 0,
    confidence: float = 0.95,
    uses_simulator: bool = False,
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
    return MethodSummary(method, len(rows), len(set(maps.tolist())), metrics, wall, cpu, steps, load1, uses_simulator)


def paired_difference(
    rows: list[dict[str, Any]], reference: list[dict[str, Any]], resamples: int, seed: int, confidence: float = 0.95,
    metric: str = "exposure",
) -> MetricSummary | None:
    """`metric` of `rows` minus that of `reference` on the (map, episode) units both ran: the mean paired
    difference with a map-resampling bootstrap interval. None when they share no unit."""
    bound = {(r["map_seed"], r["episode_seed"]): float(r[metric]) for r in reference}
    paired = [(r["map_seed"], float(r[metric]) - bound[(r["map_seed"], r["episode_seed"])])
              for r in rows if (r["map_seed"], r["episode_seed"]) in bound]  # fmt: skip
    if not paired:
        return None
    maps, diff = np.array([m for m, _ in paired]), np.array([d for _, d in paired])
    lo, hi = cluster_bootstrap_interval(diff, maps, resamples, seed, confidence)
    return MetricSummary(float(diff.mean()), lo, hi, len(diff))


def regret_to_oracle(
    rows: dict[str, list[dict[str, Any]]], resamples: int, seed: int, confidence: float
) -> dict[str, MetricSummary]:
    """Each method's exposure minus the oracle's on the (map, episode) units both ran (SPEC section 8): the
    mean paired difference with a map-resampling bootstrap interval. Empty without an oracle."""
    if ORACLE not in rows:
        return {}
    out = {}
    for method, method_rows in rows.items():
        regret = None if method == ORACLE else paired_difference(method_rows, rows[ORACLE], resamples, seed, confidence)
        if regret is not None:
            out[method] = regret
    return out
