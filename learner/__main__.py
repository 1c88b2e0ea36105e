"""`python -m learner`: train the DTQN from actors' transitions over Zenoh (or in one process, --serial).

`python -m learner --spawn-actors 1 --max-minutes 30` trains on one machine with nothing else to start: an
embedded Zenoh peer listens on 127.0.0.1, the actors and an evaluator are child processes. Stop with Ctrl-C
at any time: the checkpoint is written and the MCAP log finalized; `--resume` continues.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import tomli_w
import torch

from common.checkpoint import CheckpointError, load_checkpoint
from common.config import ConfigError, LearnerConfig, parse_cli, to_dict
from common.files import check_writable_dir
from common.runinfo import write_run_record
from common.zenoh_session import ZenohSessionError, open_session, zenoh_config
from learner.demos import record_route_demonstrations, resolve_demos
from learner.learner import Learner
from learner.metrics import MetricsSink, plot_learning_curve

log = logging.getLogger("learner")
MAX_RESTARTS = 20
"""Spawned processes that die are restarted (new incarnations) up to this many times in a run, in all; then
a dead evaluator is left dead and dead actors stop the run."""
CONFIG_ERROR_EXIT = 2
"""Exit code of `python -m actors` (and of this command) on a configuration error: never worth a restart."""


class SpawnError(RuntimeError):
    """The spawned actors keep dying: training cannot go on (the final checkpoint is still written)."""


class SpawnedProcesses:
    """Child `python -m actors` processes, restarted when they die unexpectedly."""

    def __init__(self, run_dir: Path, cfg: LearnerConfig, accepted: int = 0):
        """``accepted``: transitions the run accepted before (a resumed learner's count). The new actors go on
        with the run's epsilon schedule from there, and their seed moves with it so that they do not replay
        the maps and episodes of the first actors."""
        self.commands: list[list[str]] = []
        actor = dataclasses.replace(
            cfg.actor, train=True, zenoh=cfg.zenoh, num=cfg.spawn_actors, seed=cfg.seed + 1 + accepted,
            parent_pid=os.getpid(), epsilon_offset=cfg.actor.epsilon_offset + accepted // cfg.spawn_actors,
        )  # fmt: skip
        path = run_dir / "actors.toml"
        path.write_text(tomli_w.dumps(to_dict(actor)))
        self.commands.append([sys.executable, "-m", "actors", "--config", str(path)])
        if cfg.evaluator:
            path = run_dir / "evaluator.toml"
            path.write_text(tomli_w.dumps(to_dict(dataclasses.replace(actor, num=1, evaluator=True))))
            self.commands.append([sys.executable, "-m", "actors", "--config", str(path)])
        self.procs = [subprocess.Popen(cmd) for cmd in self.commands]
        self.restarts = 0
        self.given_up: set[int] = set()

    def watch(self) -> None:
        for i, proc in enumerate(self.procs):
            if proc.poll() is None or i in self.given_up:
                continue
            if proc.returncode == CONFIG_ERROR_EXIT:  # it would refuse the same config again at every restart
                raise SpawnError(f"the spawned process refused its configuration {self.commands[i][-1]} "
                                 f"(exit {CONFIG_ERROR_EXIT}); its error is above")  # fmt: skip
            if self.restarts < MAX_RESTARTS:
                self.restarts += 1
                log.warning("spawned process %s exited with %s; restarting (%d)", self.commands[i][-1], proc.returncode, self.restarts)
                self.procs[i] = subprocess.Popen(self.commands[i])
            elif i == 0:
                raise SpawnError(f"the spawned actors ({self.commands[0][-1]}) exited with {proc.returncode} after "
                                 f"{MAX_RESTARTS} restarts; their stderr above says why")
            else:
                self.given_up.add(i)
                log.error("spawned evaluator %s exited with %s; %d restarts used up, training on without it",
                          self.commands[i][-1], proc.returncode, MAX_RESTARTS)

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()


def progress_line(s: dict[str, float], learner: Learner, cfg: LearnerConfig) -> str:
    minutes = s["charts/minutes"]
    eta = ""
    if cfg.max_minutes:
        eta = f" ETA {max(cfg.max_minutes - minutes, 0):.1f} min"
    elif cfg.max_updates and s["learner/updates_per_s"] > 0:
        eta = f" ETA {(cfg.max_updates - s['learner/updates']) / s['learner/updates_per_s'] / 60:.1f} min"
    ev = learner.last_eval
    eval_part = f" | eval success {ev['eval/success']:.2f} exposure {ev['eval/exposure']:.2f}s" if ev else ""
    return (
        f"[{minutes:6.1f} min] updates {s['learner/updates']:.0f} ({s['learner/updates_per_s']:.1f}/s) | "
        f"transitions {s['learner/transitions_accepted']:.0f} ({s['learner/transitions_per_s']:.0f}/s) "
        f"replay {s['learner/replay_size']:.0f} spi {s['learner/samples_per_insert']:.1f} dropped {s['learner/dropped']:.0f} | "
        f"episodes {s['charts/episodes']:.0f} success {s['charts/success']:.2f} exposure {s['charts/exposure']:.1f}s "
        f"eps {s['charts/epsilon']:.2f} | loss {s['losses/loss']:.3g} lag {s['learner/policy_lag']:.1f} "
        f"actors {s['learner/actors_alive']:.0f}{eval_part}{eta}"
    )


def prepare_run_dir(cfg: LearnerConfig) -> Path:
    """Check the run dir for this run (a fresh one or --resume) and that it is writable; writes nothing in it."""
    run_dir = Path(cfg.run_dir)
    if (run_dir / "checkpoint.pt").exists() and not cfg.resume:
        raise ConfigError(f"{run_dir} already holds a checkpoint: pass --resume to continue it, or choose another --run-dir")
    if cfg.resume and not (run_dir / "checkpoint.pt").exists():
        raise ConfigError(f"--resume: no checkpoint in {run_dir}")
    return check_writable_dir(run_dir, "--run-dir")


def run(cfg: LearnerConfig, stop: threading.Event) -> Learner | None:
    """Train until stopped or a limit is reached; always checkpoints and finalizes the log at the end. None if
    stopped before training started (while recording demonstrations).

    The session is opened and a resumed checkpoint read before anything is written, so a run that cannot
    start leaves the run dir (record, log, metrics) as it was; whatever fails later, the session is closed.
    """
    if not cfg.serial:
        zenoh_config(cfg.zenoh, "learner")  # a bad Zenoh config file is a config error, found before any file
    cfg = resolve_demos(cfg)
    created = not Path(cfg.run_dir).exists()
    run_dir = prepare_run_dir(cfg)
    torch.set_num_threads(cfg.torch_threads)
    session = link = recorder = metrics = spawned = actor = None
    started = False  # a failed --resume must not overwrite the checkpoint it could not read
    try:
        if cfg.serial:
            from common.link import LocalLink

            link = LocalLink()
        else:
            from common.link import ZenohLearnerLink
            from common.wire import Keys

            session = open_session(cfg.zenoh, "learner")
            link = ZenohLearnerLink(session, Keys(cfg.zenoh.namespace))
        recording = 0.0
        if cfg.demos.route_episodes:
            if cfg.resume:  # an unreadable checkpoint fails before the recording writes anything
                load_checkpoint(run_dir / "checkpoint.pt")
            recording = record_route_demonstrations(cfg, run_dir, stop)
            if recording is None:
                log.info("stopped while recording route's demonstrations: nothing recorded, training not started")
                return None
        learner = Learner(cfg, link, run_dir)
        if cfg.resume:
            learner.restore()
        learner.elapsed_before += recording  # the recording counts against --max-minutes
        # Only now is the run sure to start: its record, log and metrics are written from here on. The record
        # holds the learner's config, whose model has the schema and width of the env it trains in.
        write_run_record(run_dir, to_dict(learner.cfg), "learner")
        if cfg.log_transitions:
            from learner.log import McapRecorder

            recorder = learner.recorder = McapRecorder(run_dir / "log", max_bytes=int(cfg.log_max_mb * 2**20))
        metrics = learner.metrics = MetricsSink(run_dir)
        learner.publish_weights()
        started = True
        if cfg.snapshot_every and learner.dqn.updates == 0:
            learner.snapshot()  # the untrained network: where a learning curve starts
        if learner.pretrain(stop):
            learner.publish_weights()
        if cfg.serial:
            # The one place both sides meet in one process: the same Actor class, over a LocalLink.
            from actors.actor import Actor

            actor = Actor(dataclasses.replace(cfg.actor, seed=cfg.seed + 1), 0, link, "serial-0")
            link.announce(actor.actor_id)  # what its liveliness token does over Zenoh: the learner counts it
        elif cfg.spawn_actors:
            spawned = SpawnedProcesses(run_dir, cfg, learner.accepted)
        where = "serial mode" if cfg.serial else (f"Zenoh config {cfg.zenoh.config_file}" if cfg.zenoh.config_file else f"listening on {cfg.zenoh.endpoint}")
        log.info("learner up: run dir %s, %s", run_dir, where)
        last_progress = last_ckpt = time.monotonic()
        while not stop.is_set():
            if actor is not None:
                for _ in range(4):
                    actor.step()
            ingested = learner.ingest()
            updated = learner.train()
            now = time.monotonic()
            if now - last_progress >= cfg.progress_seconds:
                last_progress = now
                print(progress_line(learner.report(), learner, cfg), flush=True)
                if spawned is not None:
                    spawned.watch()
            if now - last_ckpt >= cfg.checkpoint_minutes * 60:
                last_ckpt = now
                learner.checkpoint()
            if (cfg.max_minutes and learner.wall_minutes() >= cfg.max_minutes) or (
                cfg.max_updates and learner.dqn.updates >= cfg.max_updates
            ) or (cfg.max_episodes and learner.episodes >= cfg.max_episodes):
                log.info(
                    "limit reached (%.1f min, %d updates, %d episodes): stopping",
                    learner.wall_minutes(), learner.dqn.updates, learner.episodes,
                )
                break
            if not ingested and not updated and actor is None:
                stop.wait(0.005)  # idle: nothing arrived and the limiter holds updates back
    finally:
        if spawned is not None:
            spawned.stop()
        if started:
            learner.checkpoint()
            if cfg.snapshot_every and learner.dqn.updates % cfg.snapshot_every:
                learner.snapshot()  # the network the run ends with (unless the last update just kept it)
            print(progress_line(learner.report(), learner, cfg), flush=True)
        if recorder is not None:
            recorder.close()
        if metrics is not None:
            metrics.close()
        if link is not None:
            link.close()
        if session is not None:
            session.close()
        if metrics is not None:
            try:
                print(f"learning curve: {plot_learning_curve(run_dir)}")
            except (OSError, ValueError) as exc:
                log.warning("no learning curve: %s", exc)
        elif created:
            with contextlib.suppress(OSError):
                run_dir.rmdir()  # a run that never started leaves no empty run dir either
    return learner


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        cfg = parse_cli(LearnerConfig, sys.argv[1:] if argv is None else argv, __doc__)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        run(cfg, stop)
    except (ConfigError, CheckpointError, ZenohSessionError, SpawnError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return CONFIG_ERROR_EXIT
    except OSError as exc:  # e.g. the disk filled up: the session is closed, the last checkpoint kept
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        # Past the run a signal must end the process again, whatever still runs at exit.
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    return 0


if __name__ == "__main__":
    sys.exit(main())


