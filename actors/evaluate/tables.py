"""The summary tables: summary.csv, summary.md (Markdown) and summary.tex (LaTeX), with the paper's
Table I beside ours (``docs/results/table1.csv``)."""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from actors.evaluate.config import FULL_EPISODES, FULL_MAPS, EvalConfig
from actors.evaluate.stats import METRICS, Metric, MethodSummary, MetricSummary
from actors.policies.oracle import USES_SIMULATOR
from common.runinfo import git_revision

REPO = Path(__file__).resolve().parents[2]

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


def method_label(s: MethodSummary) -> str:
    """A row's name in tables and plots: the oracle, under any label, says it is no deployable method."""
    return f"{s.method} ({USES_SIMULATOR})" if s.uses_simulator else s.method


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
        f"World: `{cfg.env.world.preset}` (docs/tiers.md). "
        f"Protocol: map seeds {maps.start}..{maps.stop - 1} x episode seeds {eps.start}..{eps.stop - 1} "
        f"({len(maps) * len(eps)} episodes per method, the same for every method); code {git_revision()}. "
        f"Means with {level} intervals: Wilson for success and collision, a bootstrap resampling whole maps "
        f"({cfg.bootstrap_resamples} resamples, seed {cfg.bootstrap_seed}) for the rest. Time to goal is over "
        "successful episodes only. Generated by `python -m actors.evaluate`; see docs/evaluation.md.",
        "",
        "| method | n | " + " | ".join(m.label for m in METRICS) + " |",
        "|---|---:|" + "---:|" * len(METRICS),
    ]
    for s in summaries:
        lines.append(
            f"| {method_label(s)} | {s.episodes} | " + " | ".join(_cell_ci(m, s.metrics[m.key]) for m in METRICS) + " |"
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
        "% Generated by python -m actors.evaluate; needs \\usepackage{booktabs}.",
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
        lines.append(" & ".join([_tex(method_label(s)), str(s.episodes), *cells]) + " \\\\")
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
