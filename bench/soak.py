"""Soak: a learner and its actors as real processes for a long run, watching memory and lost transitions.

    python bench/soak.py [--minutes 20] [--actors 2] [--sample-seconds 5] [--replay-capacity 20000] [--keep]

Starts `python -m learner` (listening on a free loopback port, MCAP log on) and N `python -m actors`
processes, then every few seconds reads VmRSS from /proc/<pid>/status of every process (and of any child
they start) and prints a row. At the end it stops the actors, then the learner (SIGTERM: checkpoint and log
finalized), and prints per process the RSS at start and end, its peak and its slope in MB/min, over the whole
run and after the warm-up (the replay fills up during the warm-up, so growth there is expected; the replay
capacity is small by default so that it is full early). Transitions lost are counted from the finalized MCAP
log: every batch an actor makes carries the next sequence number, so a missing number is a batch made and
never accepted. The baseline is the run itself: the throughput of the last quarter against the second.
Figures only, no assertions.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from common.config import ZenohConfig
from common.wire import Keys, decode_stats
from common.zenoh_session import free_tcp_endpoint, open_session
from learner.log import ReadReport, iter_log

REPO = Path(__file__).resolve().parents[1]


def rss_mb(pid: int) -> float | None:
    """VmRSS of a live process in MB, or None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


@dataclasses.dataclass
class Watched:
    """One process and its RSS samples (minutes since start, MB)."""

    name: str
    pid: int
    samples: list[tuple[float, float]] = dataclasses.field(default_factory=list)

    def slope(self, after: float = 0.0) -> float:
        points = [(t, m) for t, m in self.samples if t >= after]
        if len(points) < 3:
            return float("nan")
        t, m = np.array(points).T
        return float(np.polyfit(t, m, 1)[0])


class Soak:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.run_dir = Path(args.run_dir or tempfile.mkdtemp(prefix="haven-soak-"))
        self.zcfg = ZenohConfig(namespace=f"haven/soak-{int(time.time())}", endpoint=free_tcp_endpoint())
        self.procs: dict[str, subprocess.Popen] = {}
        self.watched: dict[int, Watched] = {}
        self.restarts = 0
        self.stats: dict[str, float] = {}
        self.stats_log: list[tuple[float, dict[str, float]]] = []
        self._lock = threading.Lock()
        self.start = time.monotonic()

    def minutes(self) -> float:
        return (time.monotonic() - self.start) / 60.0

    # -- processes ------------------------------------------------------------------------------------
    def learner_command(self) -> list[str]:
        a = self.args
        return [
            sys.executable, "-m", "learner", "--run-dir", str(self.run_dir / "run"),
            "--endpoint", self.zcfg.endpoint, "--namespace", self.zcfg.namespace, "--spawn-actors", "0",
            "--max-minutes", str(a.minutes + 10), "--progress-seconds", str(a.sample_seconds),
            "--replay.capacity", str(a.replay_capacity), "--checkpoint-minutes", str(a.checkpoint_minutes),
            "--demos.route-episodes", "0",  # memory over time under the actors' stream, not the recording
        ]  # fmt: skip

    def actor_command(self, i: int) -> list[str]:
        z = self.zcfg
        return [sys.executable, "-m", "actors", "--train", "--endpoint", z.endpoint, "--namespace", z.namespace,
                "--actor-id", f"soak{i}", "--seed", str(i)]

    def spawn(self, name: str, command: list[str]) -> None:
        with open(self.run_dir / f"{name}.err", "ab") as err:
            proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=err)
        self.procs[name] = proc
        self.watched[proc.pid] = Watched(name, proc.pid)

    def _on_stats(self, sample) -> None:
        stats = decode_stats(sample.payload.to_bytes())
        with self._lock:
            self.stats = stats
            self.stats_log.append((self.minutes(), stats))

    # -- run ------------------------------------------------------------------------------------------------
    def run(self) -> None:
        a = self.args
        self.run_dir.mkdir(parents=True, exist_ok=True)
        session = open_session(self.zcfg, "observer")
        sub = session.declare_subscriber(Keys(self.zcfg.namespace).stats_learner, self._on_stats)
        try:
            self.spawn("learner", self.learner_command())
            for i in range(a.actors):
                self.spawn(f"actor{i}", self.actor_command(i))
            names = [f"actor{i}" for i in range(a.actors)]
            print(f"soak: {a.minutes} min, learner + {a.actors} actors, run dir {self.run_dir}")
            print(f"{'min':>6} {'learner MB':>10} " + " ".join(f"{n + ' MB':>10}" for n in names)
                  + f" {'updates':>8} {'accepted':>9} {'replay':>7} {'dropped':>7}")
            while self.minutes() < a.minutes:
                time.sleep(a.sample_seconds)
                self.sample()
                self.revive()
        finally:
            self.stop()
            sub.undeclare()
            session.close()
        self.report()
        if not a.keep and not a.run_dir:
            shutil.rmtree(self.run_dir, ignore_errors=True)

    def sample(self) -> None:
        now = self.minutes()
        for proc in list(self.procs.values()):  # pick up any child a process starts
            for pid in children(proc.pid):
                if pid not in self.watched:
                    self.watched[pid] = Watched(f"{self.watched[proc.pid].name}-child{pid}", pid)
        for w in self.watched.values():
            mb = rss_mb(w.pid)
            if mb is not None:
                w.samples.append((now, mb))
        rss = {w.name: w.samples[-1][1] for w in self.watched.values() if w.samples and w.samples[-1][0] == now}
        with self._lock:
            s = dict(self.stats)
        row = " ".join(f"{rss.get(name, float('nan')):10.1f}" for name in self.procs)
        print(f"{now:6.1f} {row} {s.get('learner.updates', 0):8.0f} {s.get('learner.transitions_accepted', 0):9.0f} "
              f"{s.get('learner.replay_size', 0):7.0f} {s.get('learner.dropped', 0):7.0f}", flush=True)

    def revive(self) -> None:
        """A process that died is a finding: report it and restart it (a new incarnation)."""
        for name, proc in list(self.procs.items()):
            if proc.poll() is not None:
                self.restarts += 1
                print(f"!! {name} exited with {proc.returncode}; restarting (see {self.run_dir / (name + '.err')})")
                if name == "learner":
                    resume = ["--resume"] if (self.run_dir / "run" / "checkpoint.pt").exists() else []
                    self.spawn(name, self.learner_command() + resume)
                else:
                    self.spawn(name, self.actor_command(int(name.removeprefix("actor"))))

    def stop(self) -> None:
        """Actors first (so the learner drains what they sent), then the learner: checkpoint, finalized log."""
        actors = [p for n, p in self.procs.items() if n != "learner"]
        for proc in actors:
            proc.send_signal(signal.SIGTERM)
        for proc in actors:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        learner = self.procs.get("learner")
        if learner is not None:
            time.sleep(3.0)
            learner.send_signal(signal.SIGTERM)
            try:
                learner.wait(timeout=180)
            except subprocess.TimeoutExpired:
                print("!! the learner did not stop within 180 s of SIGTERM; killed")
                learner.kill()
                learner.wait()

    # -- figures ---------------------------------------------------------------------------------------------
    def report(self) -> None:
        a = self.args
        warmup = a.minutes * a.warmup
        print(f"\nRSS per process (MB; slope by least squares, MB/min; after warm-up = from {warmup:.1f} min)")
        print(f"{'process':<22} {'start':>8} {'end':>8} {'peak':>8} {'slope':>8} {'after warm-up':>14}")
        for w in self.watched.values():
            if len(w.samples) < 2:
                continue
            mbs = [m for _, m in w.samples]
            print(f"{w.name:<22} {mbs[0]:8.1f} {mbs[-1]:8.1f} {max(mbs):8.1f} {w.slope():8.2f} {w.slope(warmup):14.2f}")
        self.throughput()
        self.losses()
        print(f"process restarts during the soak: {self.restarts}")

    def throughput(self) -> None:
        """Updates and transitions per second in the last quarter against the second quarter of the run."""
        log = self.stats_log
        if len(log) < 8:
            return

        def rate(lo: float, hi: float, key: str) -> float:
            window = [(t, s[key]) for t, s in log if lo <= t <= hi and key in s]
            if len(window) < 2:
                return float("nan")
            (t0, v0), (t1, v1) = window[0], window[-1]
            return (v1 - v0) / max((t1 - t0) * 60.0, 1e-9)

        end = log[-1][0]
        for key, label in (("learner.updates", "updates/s"), ("learner.transitions_accepted", "transitions/s")):
            second, last = rate(end / 4, end / 2, key), rate(3 * end / 4, end, key)
            print(f"{label:<14} second quarter {second:8.1f}   last quarter {last:8.1f}   ratio {last / second:5.2f}")

    def losses(self) -> None:
        report = ReadReport()
        seqs: dict[tuple[str, str], set[int]] = {}
        sizes: dict[tuple[str, str], int] = {}
        accepted = 0
        try:
            for record in iter_log(self.run_dir / "run" / "log", kinds=("transitions",), report=report):
                key = (record.data["actor"], record.data["incarnation"])
                seqs.setdefault(key, set()).add(int(record.data["seq"]))
                sizes[key] = len(record.data["action"])
                accepted += sizes[key]
        except Exception as exc:  # a bench reports what it could not read and goes on
            print(f"MCAP log unreadable: {exc}")
            return
        lost = sum((max(s) - min(s) + 1 - len(s)) * sizes[k] for k, s in seqs.items())
        produced = sum((max(s) - min(s) + 1) * sizes[k] for k, s in seqs.items())
        with self._lock:
            s = dict(self.stats)
        dropped = {k: v for k, v in s.items() if k.startswith("dropped.")}
        print(f"transitions: {produced} made and sent by {len(seqs)} actor incarnations, {accepted} accepted "
              f"(logged), {lost} lost ({lost / max(produced, 1) * 100:.3f} %); learner dropped "
              f"{s.get('learner.dropped', float('nan')):.0f} {dropped or ''}; log: {report.summary()}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=20.0, help="length of the soak")
    parser.add_argument("--actors", type=int, default=2, help="actor processes")
    parser.add_argument("--sample-seconds", type=float, default=5.0, help="seconds between RSS samples")
    parser.add_argument("--replay-capacity", type=int, default=20_000,
                        help="small, so the replay is full after the warm-up and cannot pass for a leak")
    parser.add_argument("--checkpoint-minutes", type=float, default=2.0, help="the learner's checkpoint interval")
    parser.add_argument("--warmup", type=float, default=0.25, help="fraction of the run left out of the late slope")
    parser.add_argument("--run-dir", default="", help="keep everything here (default: a temporary directory)")
    parser.add_argument("--keep", action="store_true", help="do not delete the temporary run directory")
    Soak(parser.parse_args()).run()


if __name__ == "__main__":
    main()
