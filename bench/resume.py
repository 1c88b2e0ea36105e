"""Resume continuity: how good the policy is just before a learner crash and after `--resume`.

    python bench/resume.py [--minutes-before 4] [--minutes-after 4] [--eval-maps 100 140] [--eval-episodes 5]

Trains with `python -m learner --spawn-actors 1 --save-replay` (checkpoints every minute), SIGKILLs the
learner after --minutes-before of its own clock, once a checkpoint exists (its spawned actors exit with it), restarts it with `--resume` for
--minutes-after, and compares, on validation maps (never trained on, disjoint from the protocol's 0..99):

- greedy success and exposure of the untrained net, of the checkpoint the crash left, and of the resumed
  run's final checkpoint (`actors.evaluate`, the same code and seeds for all three);
- the training episodes' success and exposure (the learner's `charts/*`) in the minute before the kill and
  in the first minute after the restart: a restart that forgot would fall back to the untrained level;
- the same figures of the same run (same seeds) trained for the same total minutes without a crash.

What the crash cost is printed too: updates trained after the last checkpoint (lost) and the outage. The
baselines are the untrained net and the uninterrupted run, evaluated in the same process. Figures only, no assertions.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from actors.evaluate import EvalConfig, evaluate
from common.checkpoint import load_checkpoint
from common.config import DemoConfig, LearnerConfig
from common.link import LocalLink
from common.zenoh_session import free_tcp_endpoint
from learner.learner import Learner

REPO = Path(__file__).resolve().parents[1]


def learner(run_dir: Path, minutes: float, endpoint: str, *extra: str) -> subprocess.Popen:
    command = [
        sys.executable, "-m", "learner", "--run-dir", str(run_dir), "--spawn-actors", "1", "--no-evaluator",
        "--endpoint", endpoint, "--namespace", f"haven/bench-resume-{os.getpid()}",
        "--save-replay", "--checkpoint-minutes", "1", "--max-minutes", str(minutes), "--progress-seconds", "2",
        "--demos.route-episodes", "0",  # the figures are about resuming training, not the recording before it
        *extra,
    ]  # fmt: skip
    return subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def metric_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def learner_minutes(run_dir: Path) -> float:
    if not (run_dir / "metrics.csv").exists():
        return 0.0
    rows = metric_rows(run_dir)
    return float(rows[-1]["minutes"]) if rows else 0.0


def window(rows: list[dict[str, str]], name: str, lo: float, hi: float) -> float:
    values = [float(r["value"]) for r in rows if r["name"] == name and lo <= float(r["minutes"]) <= hi]
    return sum(values) / len(values) if values else float("nan")


def greedy(checkpoint: Path, out: Path, args: argparse.Namespace) -> tuple[float, float]:
    cfg = EvalConfig(
        methods=("haven",), checkpoint=(f"haven={checkpoint}",), maps=tuple(args.eval_maps), episodes=args.eval_episodes,
        workers=args.workers, out=str(out), gallery_maps=(), progress=False,
    )  # fmt: skip
    (summary,) = evaluate(cfg).summaries
    return summary.metrics["success"].mean, summary.metrics["exposure"].mean


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes-before", type=float, default=4.0, help="training minutes before the SIGKILL")
    parser.add_argument("--minutes-after", type=float, default=4.0, help="training minutes after --resume")
    parser.add_argument("--eval-maps", type=int, nargs=2, default=(100, 140), help="validation map seeds [start, stop)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="greedy episodes per validation map")
    parser.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    parser.add_argument("--keep", action="store_true", help="keep the run directory and print its path")
    args = parser.parse_args()

    base = Path(tempfile.mkdtemp(prefix="haven-resume-"))
    run_dir = base / "run"
    try:
        untrained = base / "untrained"  # the seed-0 network the run starts from, before any update
        untrained_cfg = LearnerConfig(run_dir=str(untrained), demos=DemoConfig(route_episodes=0))
        Learner(untrained_cfg, LocalLink(), untrained).checkpoint()

        endpoint = free_tcp_endpoint()  # a run already training on the default port is left alone
        proc = learner(run_dir, 99, endpoint)
        # Kill by the learner's own clock (its metrics rows), once there is a checkpoint to resume from.
        while not (run_dir / "checkpoint.pt").exists() or learner_minutes(run_dir) < args.minutes_before:
            if proc.poll() is not None:
                raise SystemExit(f"the learner exited with {proc.returncode}")
            time.sleep(1.0)
        rows = metric_rows(run_dir)
        killed_minutes, updates_at_kill = float(rows[-1]["minutes"]), max(int(r["step"]) for r in rows)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        killed_at = time.monotonic()
        rows_before = len(metric_rows(run_dir))
        crashed = base / "crashed.pt"
        shutil.copy(run_dir / "checkpoint.pt", crashed)
        saved = load_checkpoint(crashed)
        resumed_minutes = saved["counters"]["minutes"]

        proc = learner(run_dir, resumed_minutes + args.minutes_after, endpoint, "--resume")
        while len(metric_rows(run_dir)) == rows_before and proc.poll() is None:
            time.sleep(0.2)
        outage = time.monotonic() - killed_at
        proc.wait()
        if proc.returncode != 0:
            raise SystemExit(f"the resumed learner exited with {proc.returncode}")
        rows = metric_rows(run_dir)
        before, after = rows[:rows_before], rows[rows_before:]

        # The reference: the same run (same seeds) for the same total minutes, never interrupted.
        reference = base / "uninterrupted"
        learner(reference, resumed_minutes + args.minutes_after, endpoint).wait()
        uninterrupted = metric_rows(reference)

        print(f"crash at {killed_minutes:.1f} min; the checkpoint it left: update "
              f"{saved['dqn']['updates']}, {saved['counters']['accepted']} transitions, replay "
              f"{saved['replay_file']}; about {max(updates_at_kill - saved['dqn']['updates'], 0)} updates lost (the last "
              f"metrics row before the kill, every 2 s, said update {updates_at_kill}); "
              f"{outage:.1f} s from the kill to the resumed learner's first metrics")
        print("\ntraining episodes (the learner's charts/*, exploring actors)")
        print(f"{'window':<38} {'success':>8} {'exposure (s)':>13}")
        end = resumed_minutes + args.minutes_after
        for label, part, lo, hi in (
            ("first minute of the run", before, 0.0, 1.0),
            ("last minute before the kill", before, killed_minutes - 1.0, killed_minutes),
            ("first minute after --resume", after, resumed_minutes, resumed_minutes + 1.0),
            ("  uninterrupted, the same minute", uninterrupted, resumed_minutes, resumed_minutes + 1.0),
            ("last minute of the resumed run", after, end - 1.0, 1e9),
            ("  uninterrupted, the same minute", uninterrupted, end - 1.0, 1e9),
        ):
            print(f"{label:<38} {window(part, 'charts/success', lo, hi):>8.3f} {window(part, 'charts/exposure', lo, hi):>13.2f}")

        maps, n = args.eval_maps, args.eval_episodes
        print(f"\ngreedy, validation maps {maps[0]}..{maps[1] - 1} x {n} episodes")
        print(f"{'network':<38} {'success':>8} {'exposure (s)':>13}")
        results = {}
        for label, ckpt in (
            ("untrained (baseline)", untrained / "checkpoint.pt"),
            ("the checkpoint the crash left", crashed),
            ("after --resume", run_dir / "checkpoint.pt"),
            ("uninterrupted, same total minutes", reference / "checkpoint.pt"),
        ):
            results[label] = greedy(ckpt, base / f"eval-{len(results)}", args)
            print(f"{label:<38} {results[label][0]:>8.3f} {results[label][1]:>13.2f}")
        base_exposure = results["untrained (baseline)"][1]
        print(f"\nexposure vs untrained: at the crash x{results['the checkpoint the crash left'][1] / base_exposure:.2f}, "
              f"after --resume x{results['after --resume'][1] / base_exposure:.2f}, uninterrupted "
              f"x{results['uninterrupted, same total minutes'][1] / base_exposure:.2f}")
    finally:
        if args.keep:
            print(f"kept {base}")
        else:
            shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    main()
