"""Where the learner's namespaced scalars go: TensorBoard event files and a CSV for plots and scripts."""

from __future__ import annotations

import csv
import math
from pathlib import Path

CSV_NAME = "metrics.csv"


class MetricsSink:
    """`scalars(dict, step, minutes)` appends one row to run_dir/metrics.csv and writes TensorBoard scalars."""

    def __init__(self, run_dir: str | Path, tensorboard: bool = True):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._csv_path = self.run_dir / CSV_NAME
        self._csv = open(self._csv_path, "a", newline="")
        self._writer = csv.writer(self._csv)
        if self._csv_path.stat().st_size == 0:
            self._writer.writerow(["minutes", "step", "name", "value"])
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.run_dir / "tensorboard"))

    def scalars(self, values: dict[str, float], step: int, minutes: float) -> None:
        for name, value in values.items():
            if value is None or (isinstance(value, float) and math.isnan(value)):
                continue
            self._writer.writerow([f"{minutes:.3f}", step, name, f"{value:.6g}"])
            if self._tb is not None:
                self._tb.add_scalar(name, value, step)
        self._csv.flush()

    def close(self) -> None:
        self._csv.close()
        if self._tb is not None:
            self._tb.close()


def read_metrics(run_dir: str | Path) -> dict[str, list[tuple[float, int, float]]]:
    """metrics.csv as {name: [(minutes, step, value), ...]}."""
    out: dict[str, list[tuple[float, int, float]]] = {}
    with open(Path(run_dir) / CSV_NAME, newline="") as f:
        for row in csv.DictReader(f):
            out.setdefault(row["name"], []).append((float(row["minutes"]), int(row["step"]), float(row["value"])))
    return out


def plot_learning_curve(
    run_dir: str | Path, out: str | Path | None = None, references: dict[str, float] | None = None
) -> Path:
    """Greedy validation success and exposure vs wall-clock minutes (training dotted, pf-fov on the same
    validation maps dashed) as a PNG. `references`: more exposure lines, e.g. the oracle's and the best
    baseline's on the same validation units ({label: exposure in s})."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = read_metrics(run_dir)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for name, ax, style in (
        ("eval/success", ax1, "o-"), ("charts/success", ax1, ":"),
        ("eval/exposure", ax2, "o-"), ("charts/exposure", ax2, ":"),
    ):  # fmt: skip
        if name in m:
            t, _, v = zip(*m[name], strict=True)
            ax.plot(t, v, style, label=name)
    for name, ax in (("baseline/success", ax1), ("baseline/exposure", ax2)):
        if name in m:
            ax.axhline(m[name][-1][2], color="gray", ls="--", label=f"pf-fov {name.split('/')[1]}")
    for i, (label, exposure) in enumerate((references or {}).items()):
        ax2.axhline(exposure, color=f"C{i + 3}", ls="-.", label=label)
    ax1.set(xlabel="wall-clock minutes", ylabel="success rate", ylim=(0, 1.05))
    ax2.set(xlabel="wall-clock minutes", ylabel="exposure (s)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a run stopped before its first episode has nothing to plot
            ax.legend(fontsize=7)
    fig.tight_layout()
    out = Path(out) if out else Path(run_dir) / "learning_curve.png"
    fig.savefig(out)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m learner.metrics RUN_DIR [--reference LABEL=EXPOSURE ...] [--out FILE]`: redraw a run's
    learning curve, with reference exposure lines measured on the same validation units."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m learner.metrics", description=main.__doc__)
    parser.add_argument("run_dir")
    parser.add_argument("--reference", nargs="*", default=[], metavar="LABEL=EXPOSURE")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    references = {}
    for item in args.reference:
        label, eq, value = item.rpartition("=")
        try:
            references[label] = float(value)
        except ValueError:
            label = ""
        if not eq or not label:
            parser.error(f"--reference takes LABEL=EXPOSURE, got {item!r}")
    try:
        print(plot_learning_curve(args.run_dir, args.out, references))
    except FileNotFoundError as exc:
        parser.error(f"no metrics in {args.run_dir}: {exc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
