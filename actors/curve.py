"""`python -m actors.curve --run-dir RUN_DIR`: a training run's learning curve, measured from its snapshots.

The learner keeps its untrained network, the online network every `--snapshot-every` updates and its last
(RUN_DIR/snapshots/update-<n>.pt). This evaluates each of them, and reference methods in the same pipeline,
on the same (map, episode) units: by default the 300 validation units (maps 100..199 x 3), six times the
units of the evaluator's rounds during training, which wander over 0.6 s from round to round without a
trend (docs/method.md). Exposure per episode is heavy-tailed (most episodes are never seen), so what tells a
snapshot from the untrained network is the paired difference on shared units, not two intervals.

Writes OUT/curve.csv (per snapshot: updates, minutes and episodes of training, exposure and success with
intervals, the ratio to the untrained network's exposure and the paired difference to it), OUT/curve.png
and OUT/summary.md, and prints the summary. The episodes are an ordinary evaluation directory (OUT/eval),
so an interrupted run resumes and new snapshots add only their own episodes.

    python -m actors.curve --run-dir runs/haven
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from actors.evaluate import EvalConfig, MethodSummary, evaluate, method_label, paired_difference, summary_command
from actors.evaluate.plots import save_figure
from common.checkpoint import SNAPSHOT_DIR, CheckpointError, load_checkpoint
from common.config import ConfigError, EnvConfig, flag
from common.files import atomic_write_text
from common.pipeline import env_from_record
from common.runinfo import git_revision

TARGET_RATIO = 0.6
"""Issue #10's learning-curve target: the last snapshot seen at most this share of the untrained one."""
SNAPSHOT_NAME = re.compile(r"update-(\d+)\.pt")


@dataclasses.dataclass
class CurveConfig:
    """`python -m actors.curve`: a run's learning curve from its snapshots, beside reference methods."""

    run_dir: str = "runs/haven"
    """The training run (its snapshots/ directory, written by `python -m learner`)."""
    out: str = ""
    """Output directory: curve.csv, curve.png, summary.md and eval/, the evaluation directory (its per-episode
    CSVs are the resume state); empty = RUN_DIR/curve."""
    maps: tuple[int, int] = (100, 200)
    """Map seeds [start, stop): the validation maps by default, disjoint from the training maps and from
    the evaluation maps 0..99."""
    episodes: int = 3
    """Episodes per map."""
    references: tuple[str, ...] = ("goal", "route", "route-imagined=route", "dwa", "oracle")
    """Reference methods run in the snapshots' pipeline on the same units: the tracker alone, the best
    deployable baselines (the hand-written rule over the lookahead features and over the imagined ones;
    DWA, the least-seen planner) and the oracle (uses the simulator). NAME=METHOD runs METHOD under the
    name NAME (with its own --option NAME.KEY=VALUE)."""
    option: tuple[str, ...] = ("oracle.lookahead=20", "route-imagined.features=imagined")
    """Constructor options of the references as NAME.KEY=VALUE (the default: the tables' oracle, and route
    over the imagined features); those of a name that is not among the references are left out."""
    workers: int = 2
    """Worker processes of the evaluation."""


@dataclasses.dataclass
class Snapshot:
    path: Path
    updates: int
    minutes: float
    episodes: int
    policy: str
    """The method the network was trained as (the run's actor.policy)."""
    pipeline: dict[str, Any]


def find_snapshots(run_dir: str | Path) -> list[Snapshot]:
    """The run's snapshots in update order; ConfigError without any, or with one that cannot be read."""
    folder = Path(run_dir) / SNAPSHOT_DIR
    paths = sorted(folder.glob("update-*.pt")) if folder.is_dir() else []
    found = []
    for path in paths:
        if not SNAPSHOT_NAME.fullmatch(path.name):
            continue
        try:
            state = load_checkpoint(path)
        except CheckpointError as exc:
            raise ConfigError(f"snapshot {exc}") from None
        counters = state.get("counters", {})
        try:
            updates, policy = int(state["dqn"]["updates"]), str(state["config"]["actor"]["policy"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"{path} is a checkpoint without a learner's update count and config") from None
        found.append(Snapshot(
            path, updates, float(counters.get("minutes", math.nan)), int(counters.get("episodes", 0)), policy,
            state.get("pipeline"),
        ))  # fmt: skip
    if not found:
        raise ConfigError(
            f"no snapshots in {folder}: train with --snapshot-every N (the default keeps one every 10,000 updates)"
        )
    if len({s.policy for s in found}) > 1 or any(s.pipeline != found[0].pipeline for s in found):
        raise ConfigError(f"the snapshots in {folder} come from more than one method or pipeline")
    return sorted(found, key=lambda s: s.updates)


def label(snapshot: Snapshot) -> str:
    return f"{snapshot.policy}-u{snapshot.updates}"


def ratio_interval(
    rows: list[dict[str, Any]], reference: list[dict[str, Any]], resamples: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """Mean exposure of `rows` over that of `reference` on their shared units, with a percentile interval
    from resampling whole maps (the same draws for both)."""
    base = {(r["map_seed"], r["episode_seed"]): float(r["exposure"]) for r in reference}
    shared = [(r["map_seed"], float(r["exposure"]), base[(r["map_seed"], r["episode_seed"])])
              for r in rows if (r["map_seed"], r["episode_seed"]) in base]  # fmt: skip
    maps = np.array([m for m, _, _ in shared])
    ids, inverse = np.unique(maps, return_inverse=True)
    num = np.bincount(inverse, weights=[x for _, x, _ in shared], minlength=len(ids))
    den = np.bincount(inverse, weights=[y for _, _, y in shared], minlength=len(ids))
    draws = np.random.default_rng(seed).integers(0, len(ids), (resamples, len(ids)))
    with np.errstate(invalid="ignore", divide="ignore"):
        ratios = num[draws].sum(axis=1) / den[draws].sum(axis=1)
    tail = (1 - confidence) / 2
    lo, hi = np.quantile(ratios[np.isfinite(ratios)], [tail, 1 - tail]) if np.isfinite(ratios).any() else (math.nan,) * 2
    return float(num.sum() / den.sum()) if den.sum() > 0 else math.nan, float(lo), float(hi)


def references(cfg: CurveConfig) -> list[tuple[str, str]]:
    """(name, method) of each reference (NAME=METHOD, or a method under its own name)."""
    return [(name, method or name) for name, _, method in (r.partition("=") for r in cfg.references)]


def run(cfg: CurveConfig) -> tuple[list[Snapshot], dict[str, MethodSummary], dict[str, list[dict[str, Any]]]]:
    """The snapshots, each method's summary and its episode rows on the curve's units."""
    snapshots = find_snapshots(cfg.run_dir)
    try:
        env = env_from_record(snapshots[0].pipeline, EnvConfig())
    except ConfigError as exc:
        raise ConfigError(f"snapshot {snapshots[0].path}: {exc}") from None
    names = [f"{label(s)}={s.policy}" for s in snapshots]
    eval_cfg = EvalConfig(
        methods=(*names, *cfg.references), maps=cfg.maps, episodes=cfg.episodes, workers=cfg.workers,
        out=str(Path(cfg.out) / "eval"), gallery_maps=(), env=env,
        option=tuple(o for o in cfg.option if o.partition(".")[0] in dict(references(cfg))),
        checkpoint=tuple(f"{label(s)}={s.path}" for s in snapshots),
    )  # fmt: skip
    report = evaluate(eval_cfg)
    units = {(m, e) for m in eval_cfg.map_seeds() for e in eval_cfg.episode_seeds()}
    rows = {name: [r for r in loaded.rows if (r["map_seed"], r["episode_seed"]) in units]
            for name, loaded in report.dropped.items()}  # fmt: skip
    return snapshots, {s.method: s for s in report.summaries}, rows


def command(cfg: CurveConfig) -> str:
    """`python -m actors.curve` with every option `cfg` sets away from its default: what regenerates the curve."""
    default, words = CurveConfig(), ["python -m actors.curve"]
    for field in dataclasses.fields(CurveConfig):
        value = getattr(cfg, field.name)
        if field.name == "run_dir" or value != getattr(default, field.name):
            words.append(flag(field.name))
            words += [str(v) for v in value] if isinstance(value, tuple) else [str(value)]
    return " ".join(words)


def summary(
    cfg: CurveConfig, snapshots: list[Snapshot], summaries: dict[str, MethodSummary], rows: dict[str, list[dict[str, Any]]]
) -> str:
    """The summary's markdown; writes OUT/curve.csv and OUT/curve.png beside it."""
    out = Path(cfg.out)
    units = (cfg.maps[1] - cfg.maps[0]) * cfg.episodes
    first = label(snapshots[0])
    lines = [
        f"# Learning curve of {cfg.run_dir}",
        "",
        f"Maps {cfg.maps[0]}..{cfg.maps[1] - 1} x {cfg.episodes} episodes ({units} units, the same for every "
        f"snapshot and reference); code {git_revision()}. Exposure in s, mean [95 % map-bootstrap interval]; the "
        f"ratio and the paired difference are to the first snapshot ({snapshots[0].updates} updates"
        f"{', the untrained network' if snapshots[0].updates == 0 else ''}). Generated by `{command(cfg)}`.",
        "",
        "| updates | minutes | episodes | exposure (s) | success | ratio to the first | paired to the first (s) |",
        "|---:|---:|---:|---|---:|---|---|",
    ]
    csv = ["updates,minutes,episodes,exposure,exposure_lo,exposure_hi,success,ratio,ratio_lo,ratio_hi,paired,paired_lo,paired_hi"]
    for snap in snapshots:
        s = summaries[label(snap)]
        e, ok = s.metrics["exposure"], s.metrics["success"].mean
        r = ratio_interval(rows[label(snap)], rows[first])
        d = paired_difference(rows[label(snap)], rows[first], 2000, 0)
        lines.append(
            f"| {snap.updates:,} | {snap.minutes:.1f} | {snap.episodes:,} | {e.mean:.2f} [{e.lo:.2f}, {e.hi:.2f}] | {ok:.3f} | "
            f"{r[0]:.2f}x [{r[1]:.2f}, {r[2]:.2f}] | {d.mean:+.3f} [{d.lo:+.3f}, {d.hi:+.3f}] |"
        )
        csv.append(",".join(f"{v:.6g}" for v in (snap.updates, snap.minutes, snap.episodes, e.mean, e.lo, e.hi, ok, *r, d.mean, d.lo, d.hi)))
    lines += ["", "| reference | exposure (s) | success | ratio to the first snapshot |", "|---|---|---:|---|"]
    for name, _ in references(cfg):
        s = summaries[name]
        e, r = s.metrics["exposure"], ratio_interval(rows[name], rows[first])
        lines.append(f"| {method_label(s)} | {e.mean:.2f} [{e.lo:.2f}, {e.hi:.2f}] | {s.metrics['success'].mean:.3f} | {r[0]:.2f}x |")
    last = ratio_interval(rows[label(snapshots[-1])], rows[first])
    verdict = "met" if last[2] <= TARGET_RATIO else "not met"
    lines += ["", f"The last snapshot is seen {last[0]:.2f}x [{last[1]:.2f}, {last[2]:.2f}] as long as the first; "
              f"the target ({TARGET_RATIO}x, with the whole interval below it) is {verdict}.", ""]  # fmt: skip
    atomic_write_text(out / "curve.csv", "\n".join(csv) + "\n")
    plot(cfg, snapshots, summaries, out / "curve.png")
    return "\n".join(lines)


def plot(cfg: CurveConfig, snapshots: list[Snapshot], summaries: dict[str, MethodSummary], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [s.updates for s in snapshots]
    e = [summaries[label(s)].metrics["exposure"] for s in snapshots]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    ax.errorbar(x, [m.mean for m in e], yerr=[[m.mean - m.lo for m in e], [m.hi - m.mean for m in e]],
                fmt="o-", capsize=3, label=f"{snapshots[0].policy} snapshots (95 % interval)")  # fmt: skip
    ax.axhline(TARGET_RATIO * e[0].mean, color="k", ls=":", label=f"target: {TARGET_RATIO}x the first")
    for i, (name, _) in enumerate(references(cfg)):
        s = summaries[name]
        tag = " (uses the simulator)" if s.uses_simulator else ""
        ax.axhline(s.metrics["exposure"].mean, color=f"C{i + 1}", ls="--", label=f"{name}{tag}")
    n = (cfg.maps[1] - cfg.maps[0]) * cfg.episodes
    ax.set(xlabel="updates", ylabel="exposure (s)", ylim=(0, None),
           title=f"{cfg.run_dir}: maps {cfg.maps[0]}..{cfg.maps[1] - 1} x {cfg.episodes} ({n} units)")  # fmt: skip
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    def measure(cfg: CurveConfig) -> str:
        cfg.out = cfg.out or str(Path(cfg.run_dir) / "curve")  # summary_command writes summary.md there
        return summary(cfg, *run(cfg))

    return summary_command(CurveConfig, argv, __doc__, measure)


if __name__ == "__main__":
    sys.exit(main())
