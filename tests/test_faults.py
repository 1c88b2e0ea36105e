"""Faults survived, on real processes and real Zenoh sessions on 127.0.0.1 (SPEC section 4).

Each test injects one fault into a running system and checks what the SPEC promises: an actor that freezes
or dies is noticed through liveliness while training goes on, and its restart is a new incarnation; a
SIGKILLed learner resumes from its last atomic checkpoint (model, optimizer, counters, replay) and the actor
that kept running reconnects by itself; actors without a learner buffer a bounded amount; the MCAP log is
finalized on SIGTERM and readable and recoverable after SIGKILL; a corrupt checkpoint or weights payload is
refused and the previous state kept. ``pytest -s`` prints the figures docs/reliability.md quotes.

Waits end as soon as their condition holds; their deadlines only bound a hang on a slow, shared machine.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import io
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
import torch
import zenoh

from actors.actor import Actor
from common.checkpoint import load_checkpoint
from common.config import LearnerConfig, ZenohConfig, parse_cli
from common.link import LocalLink, ZenohActorLink, ZenohLearnerLink
from common.model import model_to_dict
from common.wire import (
    Keys, decode_stats, decode_transitions, decode_weights, encode_transitions, encode_weights, synthetic_transitions,
)
from common.zenoh_session import free_tcp_endpoint, open_session
from learner.learner import Learner
from learner.log import McapRecorder, ReadReport, iter_log
from tests.test_training import small_config

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DEADLINE_S = 120.0
LEASE_S = 10.0
"""Zenoh's default liveliness lease: a frozen peer (its TCP link still open) is only noticed after it."""
ACTOR_BATCH = 16
ACTOR_FLAGS = ("--publish-batch", str(ACTOR_BATCH), "--env.world.max-steps", "200")
LEARNER_FLAGS = (
    "--spawn-actors", "0", "--replay.capacity", "20000", "--replay.min-size", "64",
    "--replay.samples-per-insert", "4", "--publish-every", "5", "--progress-seconds", "0.5",
    "--actor.env.world.max-steps", "200", "--demos.route-episodes", "0",
)  # fmt: skip


def figure(text: str) -> None:
    """A measured figure for docs/reliability.md (visible with ``pytest -s``)."""
    print(f"\n[figure] {text}", flush=True)


def loopback(name: str) -> ZenohConfig:
    return ZenohConfig(namespace=f"haven/faults-{name}-{os.getpid()}", endpoint=free_tcp_endpoint())


def zenoh_flags(zcfg: ZenohConfig) -> list[str]:
    return ["--endpoint", zcfg.endpoint, "--namespace", zcfg.namespace]


def actor_command(zcfg: ZenohConfig, actor_id: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "actors", "--train", *zenoh_flags(zcfg), "--actor-id", actor_id, *ACTOR_FLAGS, *extra]


def learner_command(run_dir: Path, zcfg: ZenohConfig, *extra: str) -> list[str]:
    """LEARNER_FLAGS (flag-value pairs) with those that ``extra`` sets again left out: options are given once."""
    overridden = {a for a in extra if a.startswith("--")}
    pairs = zip(LEARNER_FLAGS[::2], LEARNER_FLAGS[1::2], strict=True)
    defaults = [x for flag, value in pairs if flag not in overridden for x in (flag, value)]
    return [sys.executable, "-m", "learner", "--run-dir", str(run_dir), *zenoh_flags(zcfg), *defaults, *extra]


class Processes:
    """The subprocesses of one test, logging to files; every one still running is SIGKILLed at close()."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.expected_running: set[str] = set()
        self.orphans: list[int] = []
        """Pids this test caused to exist outside ``procs`` (a launcher's children), killed at close()."""

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        with open(self.log_dir / f"{name}.out", "wb") as out, open(self.log_dir / f"{name}.err", "wb") as err:
            proc = subprocess.Popen(argv, cwd=REPO, stdout=out, stderr=err)
        self.procs[name] = proc
        self.expected_running.add(name)
        return proc

    def signal(self, name: str, sig: int) -> None:
        if sig in (signal.SIGKILL, signal.SIGTERM):
            self.expected_running.discard(name)
        self.procs[name].send_signal(sig)

    def wait(self, name: str, timeout: float = 60.0) -> int:
        self.expected_running.discard(name)
        return self.procs[name].wait(timeout=timeout)

    def stderr(self, name: str) -> str:
        return (self.log_dir / f"{name}.err").read_text(errors="replace")

    def check(self) -> None:
        """Fail at once (with its stderr) if a process that should be running has exited."""
        for name in self.expected_running:
            code = self.procs[name].poll()
            if code is not None:
                pytest.fail(f"{name} exited with {code}:\n{self.stderr(name)[-3000:]}")

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)  # a stopped process cannot act on anything else
                proc.kill()
            proc.wait()
        for pid in self.orphans:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


@pytest.fixture
def processes(tmp_path: Path) -> Iterator[Processes]:
    procs = Processes(tmp_path)
    try:
        yield procs
    finally:
        procs.close()


def wait_until(
    condition: Callable[[], bool],
    what: str,
    *,
    step: Callable[[], object] | None = None,
    processes: Processes | None = None,
    interval: float = 0.0,
    timeout: float = DEADLINE_S,
) -> float:
    """Call ``step`` (or sleep) until ``condition()`` holds, evaluated at most every ``interval`` s; returns
    the seconds it took. Fails after ``timeout`` or as soon as one of ``processes`` exits unexpectedly."""
    start = last = time.monotonic()
    while True:
        now = time.monotonic()
        if now - last >= interval or now == start:
            last = now
            if condition():
                return time.monotonic() - start
        if processes is not None:
            processes.check()
        if now - start > timeout:
            pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}")
        if step is None or not step():
            time.sleep(0.01)


class Tap:
    """A subscription in the test process that keeps (arrival time, payload) of every sample on ``key``."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.samples: list[tuple[float, bytes]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append((time.monotonic(), sample.payload.to_bytes()))

    def since(self, t: float) -> list[bytes]:
        with self._lock:
            return [payload for arrived, payload in self.samples if arrived >= t]

    def close(self) -> None:
        self._sub.undeclare()


class StatsTap(Tap):
    """NS/stats/learner as an operator's dashboard sees it (decoded; '/' in names became '.')."""

    def latest(self) -> dict[str, float]:
        with self._lock:
            return decode_stats(self.samples[-1][1]) if self.samples else {}

    def decoded_since(self, t: float) -> list[dict[str, float]]:
        return [decode_stats(p) for p in self.since(t)]


@contextlib.contextmanager
def learner_over_zenoh(cfg: LearnerConfig, run_dir: Path, *, record: bool = False) -> Iterator[Learner]:
    """A Learner in this process behind a real ZenohLearnerLink (listening), with weights v1 published; torch
    limited to cfg.torch_threads meanwhile, as `python -m learner` does (the actors need the other core)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(cfg.torch_threads)
    session = open_session(cfg.zenoh, "learner")
    link = ZenohLearnerLink(session, Keys(cfg.zenoh.namespace))
    recorder = McapRecorder(run_dir / "log", flush_interval=0.5) if record else None
    try:
        learner = Learner(cfg, link, run_dir, recorder)
        learner.publish_weights()
        yield learner
    finally:
        if recorder is not None:
            recorder.close()
        link.close()
        session.close()
        torch.set_num_threads(threads)


def learner_step(learner: Learner) -> int:
    """One short turn of the learner loop (ingest, then at most one update), so waits notice changes soon."""
    return learner.ingest() + learner.train(max_updates=1)


@dataclasses.dataclass(frozen=True)
class LoggedBatch:
    actor: str
    incarnation: str
    seq: int
    policy_version: int
    log_time: int


def logged_batches(source: Path, report: ReadReport | None = None) -> list[LoggedBatch]:
    """The transition batches an MCAP log holds (one file or a run's log directory), in file order."""
    batches = []
    for record in iter_log(source, kinds=("transitions",), report=report):
        data = record.data
        batches.append(LoggedBatch(data["actor"], data["incarnation"], int(data["seq"]), int(data["policy_version"]),
                                   record.log_time))
    return batches


def missing_seqs(seqs: list[int]) -> int:
    """Batches absent between the first and the last sequence number seen."""
    return max(seqs) - min(seqs) + 1 - len(set(seqs))


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def flip_low_mantissa_byte(torch_file: bytes) -> bytes:
    """``torch_file`` (a torch.save zip) with one bit flipped in the first float of its largest tensor: the
    value stays finite and changes by ~1e-7 relative, the silent corruption a disk or a link can cause."""
    with zipfile.ZipFile(io.BytesIO(torch_file)) as archive:
        info = max(archive.infolist(), key=lambda i: i.file_size)
    data = bytearray(torch_file)
    name_len, extra_len = struct.unpack_from("<HH", data, info.header_offset + 26)  # local file header
    data[info.header_offset + 30 + name_len + extra_len] ^= 0x01
    return bytes(data)


# ------------------------------------------------------------------------------------------------ actors


def test_frozen_or_killed_actor_is_noticed_training_goes_on_and_its_restart_is_a_new_incarnation(
    tmp_path: Path, processes: Processes
) -> None:
    zcfg = loopback("actor")
    cfg = small_config(tmp_path / "run", zenoh=zcfg)
    with learner_over_zenoh(cfg, tmp_path / "run", record=True) as learner:
        wait = functools.partial(wait_until, step=functools.partial(learner_step, learner), processes=processes)
        log_dir = learner.recorder.run_dir
        processes.start("victim", actor_command(zcfg, "victim"))
        processes.start("steady", actor_command(zcfg, "steady"))
        wait(lambda: {"victim-0", "steady-0"} <= learner.incarnations.keys() and learner.dqn.updates > 0,
             "both actors' transitions and the first updates")
        first_incarnation = learner.incarnations["victim-0"]

        # Frozen: the TCP link stays open, so only the liveliness lease reveals it.
        processes.signal("victim", signal.SIGSTOP)
        frozen_noticed = wait(lambda: "victim-0" not in learner.alive, "the frozen actor to leave")
        updates = learner.dqn.updates
        wait(lambda: learner.dqn.updates >= updates + 5, "updates with the frozen actor gone")
        processes.signal("victim", signal.SIGCONT)
        thawed_at = time.time_ns()

        def victim_sent_again() -> bool:
            learner.recorder.flush()
            return any(b.actor == "victim-0" and b.log_time > thawed_at for b in logged_batches(log_dir))

        wait(lambda: "victim-0" in learner.alive and victim_sent_again(), "the thawed actor's transitions",
             interval=1.0)

        # Killed: the kernel closes its socket, so the leave shows well before the lease.
        processes.signal("victim", signal.SIGKILL)
        killed_noticed = wait(lambda: "victim-0" not in learner.alive, "the killed actor to leave")
        killed_at, updates = time.time_ns(), learner.dqn.updates
        wait(lambda: learner.dqn.updates >= updates + 5, "updates after the kill")
        restarted_at = time.time_ns()
        processes.start("victim-restarted", actor_command(zcfg, "victim"))
        wait(lambda: learner.incarnations["victim-0"] != first_incarnation and "victim-0" in learner.alive,
             "the restarted actor's new incarnation")
        learner.ingest()

        assert sum(learner.dropped.values()) == 0 and learner.link.dropped == 0
        learner.recorder.flush()
        batches = logged_batches(log_dir)
        victim = [b for b in batches if b.actor == "victim-0"]
        lives = list(dict.fromkeys(b.incarnation for b in victim))
        assert lives == [first_incarnation, learner.incarnations["victim-0"]]
        first_life = [b.seq for b in victim if b.incarnation == first_incarnation]
        assert min(b.seq for b in victim if b.incarnation != first_incarnation) == 0, "a new incarnation starts afresh"
        assert any(b.log_time > thawed_at for b in victim if b.incarnation == first_incarnation)
        assert any(b.actor == "steady-0" and killed_at < b.log_time < restarted_at for b in batches), (
            "the other actor's transitions kept arriving while the victim was gone"
        )
        figure(
            f"actor SIGSTOP noticed after {frozen_noticed:.1f} s (lease {LEASE_S:.0f} s); SIGKILL noticed after "
            f"{killed_noticed:.1f} s; batches missing across the freeze: {missing_seqs(first_life)} of "
            f"{len(first_life)}; restart: new incarnation from seq 0; learner dropped 0"
        )


def test_a_frozen_actor_does_not_hold_up_the_weights_broadcast(tmp_path: Path, processes: Processes) -> None:
    zcfg = loopback("frozen")
    with learner_over_zenoh(small_config(tmp_path, zenoh=zcfg), tmp_path) as learner:
        processes.start("frozen", actor_command(zcfg, "frozen"))
        wait_until(lambda: "frozen-0" in learner.incarnations, "the actor's transitions",
                   step=functools.partial(learner_step, learner), processes=processes)
        learner.link.actor_events()
        processes.signal("frozen", signal.SIGSTOP)
        try:
            for _ in range(100):  # ~28 MB: far beyond what loopback TCP buffers hold for a reader that sleeps
                learner.publish_weights()
        finally:
            processes.signal("frozen", signal.SIGCONT)
        events: list[tuple[str, bool]] = []

        def published_again() -> bool:
            events.extend(learner.link.actor_events())
            return any(actor == "frozen-0" for actor, _ in learner.link.take_transitions(512))

        # A link cut under the broadcast shows as a leave before the thawed actor can deliver anything again
        # (it would have to reconnect first), so its next transitions end the watch, however slow the machine.
        wait_until(published_again, "the thawed actor's transitions", processes=processes)
        assert ("frozen-0", False) not in events, "the learner cut the frozen actor off instead of moving on"


def test_actor_children_exit_when_their_launcher_is_killed(tmp_path: Path, processes: Processes) -> None:
    zcfg = loopback("orphans")
    session = open_session(zcfg, "learner")
    link = ZenohLearnerLink(session, Keys(zcfg.namespace))
    alive: set[str] = set()

    def track() -> bool:
        for actor, joined in link.actor_events():
            (alive.add if joined else alive.discard)(actor)
        return False

    try:
        launcher = processes.start("launcher", actor_command(zcfg, "family", "--num", "2"))
        wait_until(lambda: {"family-0", "family-1"} <= alive, "both actors' tokens", step=track, processes=processes)
        children = [pid for pid in child_pids(launcher.pid) if b"spawn_main" in cmdline(pid)]
        processes.orphans += child_pids(launcher.pid)
        assert len(children) == 1
        processes.signal("launcher", signal.SIGKILL)
        wait_until(lambda: not Path(f"/proc/{children[0]}").exists() and "family-1" not in alive,
                   "the child actor to exit", step=track)
    finally:
        link.close()
        session.close()


def test_spawned_actors_exit_when_their_learner_is_killed(tmp_path: Path, processes: Processes) -> None:
    zcfg = loopback("spawned")
    command = learner_command(tmp_path / "run", zcfg, "--spawn-actors", "1", "--no-evaluator")
    learner = processes.start("learner", command)

    def spawned() -> list[int]:
        return [pid for pid in child_pids(learner.pid) if b"actors" in cmdline(pid)]

    wait_until(lambda: "joined" in processes.stderr("learner") and len(spawned()) == 1, "the spawned actor to join",
               processes=processes)
    (actor,) = spawned()
    processes.orphans.append(actor)
    processes.signal("learner", signal.SIGKILL)
    wait_until(lambda: not Path(f"/proc/{actor}").exists(), "the spawned actor to exit")


def cmdline(pid: int) -> bytes:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    return b""


def child_pids(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            with contextlib.suppress(OSError):
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
    return found


def test_actor_without_a_learner_buffers_a_bounded_amount_and_delivers_the_newest_later(tmp_path: Path) -> None:
    zcfg = loopback("lonely")  # nobody listens here until the learner end opens below
    cfg = dataclasses.replace(small_config(tmp_path).actor, zenoh=zcfg, publish_batch=8, max_buffered=48)
    actor_session = open_session(zcfg, "actor")
    link = ZenohActorLink(actor_session, Keys(zcfg.namespace), "lonely-0")
    learner_session = learner_link = None
    try:
        actor = Actor(cfg, 0, link, "lonely-0")
        while actor.dropped < 4 * cfg.publish_batch:
            actor.step()
        assert not link.learner_alive() and actor.published == 0
        assert 0 < actor.buffered <= cfg.max_buffered
        assert actor.decisions == actor.buffered + actor.dropped + len(actor.adder)

        learner_session = open_session(zcfg, "learner")
        learner_link = ZenohLearnerLink(learner_session, Keys(zcfg.namespace))
        received: list[int] = []
        # The actor is not stepped meanwhile, so what it dropped stays fixed: batches 0 .. dropped_batches-1.
        reconnect = wait_until(link.learner_alive, "the actor to see the learner")
        dropped_batches = actor.dropped // cfg.publish_batch

        def delivered() -> bool:
            for _, payload in learner_link.take_transitions(100):
                batch = decode_transitions(payload, history=cfg.env.candidates.history, expected_actor="lonely-0")
                received.append(batch.seq)
            return actor.published > 0 and not actor.outbox and len(received) == actor.seq - dropped_batches

        wait_until(delivered, "the buffered batches", step=actor.step)
        assert received == list(range(dropped_batches, actor.seq)), "the newest kept, in order, none lost"
        assert actor.published == len(received) * cfg.publish_batch
        assert actor.decisions == actor.published + actor.dropped + actor.buffered + len(actor.adder)
        figure(f"no learner: kept the newest {cfg.max_buffered} transitions, dropped and counted "
               f"{actor.dropped}; delivered in order {reconnect:.1f} s after a learner appeared")
    finally:
        for closable in (learner_link, learner_session, link, actor_session):
            if closable is not None:
                closable.close()


# --------------------------------------------------------------------------------------- weights payloads


@contextlib.contextmanager
def actor_with_weights(tmp_path: Path) -> Iterator[tuple[Actor, Learner, bytes]]:
    """An in-process Actor over a real ZenohActorLink that has applied the learner's weights v1 (also
    yielded, as the bytes the learner broadcast)."""
    zcfg = loopback("weights")
    cfg = small_config(tmp_path, zenoh=zcfg)
    with learner_over_zenoh(cfg, tmp_path) as learner:
        session = open_session(zcfg, "actor")
        link = ZenohActorLink(session, Keys(zcfg.namespace), "weights-0")
        try:
            actor = Actor(cfg.actor, 0, link, "weights-0")
            wait_until(lambda: actor.client.version == 1, "weights v1", step=lambda: actor.client.poll())
            settle = time.monotonic() + 0.5  # a late weights/latest reply may still bring v1 again
            while time.monotonic() < settle:
                actor.client.poll()
            yield actor, learner, encode_weights(1, model_to_dict(cfg.model), learner.dqn.online.state_dict())
        finally:
            link.close()
            session.close()


def send_and_wait_refused(actor: Actor, learner: Learner, payload: bytes) -> None:
    refused = actor.client.refused
    learner.link.put_weights(payload)
    wait_until(lambda: actor.client.refused > refused or actor.client.version != 1, "the payload to be judged",
               step=lambda: actor.client.poll())


def keeps_acting_with_v1(actor: Actor) -> None:
    model = actor.client.model
    decisions = actor.decisions
    for _ in range(3):
        actor.step()
    assert actor.decisions == decisions + 3
    assert actor.client.version == 1 and actor.client.model is model


def test_truncated_weights_are_refused_and_the_actor_acts_on_with_the_previous(tmp_path: Path) -> None:
    with actor_with_weights(tmp_path) as (actor, learner, good):
        message = msgpack.unpackb(good)
        blob = message["state_dict"]
        cuts = (0, 100, len(blob) // 2, len(blob) - 1)
        truncated = [good[: len(good) // 2], good[:-1]]
        truncated += [msgpack.packb({**message, "version": 2, "state_dict": blob[:cut]}) for cut in cuts]
        for payload in truncated:
            send_and_wait_refused(actor, learner, payload)
        assert actor.client.refused == len(truncated)
        keeps_acting_with_v1(actor)


def test_bit_flipped_weights_are_refused(tmp_path: Path) -> None:
    with actor_with_weights(tmp_path) as (actor, learner, good):
        message = msgpack.unpackb(good)
        flipped = flip_low_mantissa_byte(message["state_dict"])
        # torch itself loads the flipped blob: only its values differ from the original's.
        loaded = torch.load(io.BytesIO(flipped), weights_only=True)
        assert any(not torch.equal(loaded[name], tensor) for name, tensor in decode_weights(good)[2].items())
        send_and_wait_refused(actor, learner, msgpack.packb({**message, "version": 2, "state_dict": flipped}))
        keeps_acting_with_v1(actor)


# ------------------------------------------------------------------------------------------------ checkpoints


@pytest.fixture(scope="module")
def corrupt_resumes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int | None, str, dict, dict]]:
    """A valid run directory, damaged two ways, each resumed by `python -m learner --resume`:
    name -> (exit code, stderr, file digests before, file digests after)."""
    base = tmp_path_factory.mktemp("valid-run")
    cfg = small_config(base, save_replay=True)
    link = LocalLink()
    learner = Learner(cfg, link, base)
    rng = np.random.default_rng(0)
    for seq in range(4):
        batch = synthetic_transitions(rng, batch=32, actor="seed-0", seq=seq)
        link.put_transitions("seed-0", encode_transitions(batch))
    learner.ingest()
    assert learner.train() > 0
    learner.checkpoint()
    raw = (base / "checkpoint.pt").read_bytes()
    damaged = {"truncated": raw[: len(raw) // 2], "bit-flipped": flip_low_mantissa_byte(raw)}
    replay_name = load_checkpoint(base / "checkpoint.pt")["replay_file"]
    runs = {}
    for name, content in damaged.items():
        run_dir = tmp_path_factory.mktemp(name)
        shutil.copy(base / replay_name, run_dir / replay_name)
        (run_dir / "checkpoint.pt").write_bytes(content)
        before = {f: sha256(run_dir / f) for f in ("checkpoint.pt", replay_name)}
        command = [sys.executable, "-m", "learner", "--run-dir", str(run_dir), "--resume", "--serial", "--save-replay",
                   "--max-updates", "1", "--replay.capacity", "5000", "--replay.min-size", "64"]
        proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        runs[name] = (run_dir, before, proc)
    results = {}
    for name, (run_dir, before, proc) in runs.items():
        _, err = proc.communicate(timeout=DEADLINE_S)
        after = {f: sha256(run_dir / f) for f in before}
        results[name] = (proc.returncode, err.decode(errors="replace"), before, after)
    return results


@pytest.mark.parametrize("damage", ["truncated", "bit-flipped"])
def test_damaged_checkpoint_makes_resume_fail_with_a_clear_error(corrupt_resumes, damage: str) -> None:
    code, err, _, _ = corrupt_resumes[damage]
    assert code == 2
    assert "error:" in err and "checkpoint.pt" in err and "Traceback" not in err


def test_a_failed_resume_leaves_checkpoint_and_replay_untouched(corrupt_resumes) -> None:
    _, _, before, after = corrupt_resumes["truncated"]
    assert after == before


def test_a_crash_between_the_replay_and_the_checkpoint_write_resumes_from_the_previous_pair(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = small_config(tmp_path, save_replay=True)
    link, rng = LocalLink(), np.random.default_rng(0)
    learner = Learner(cfg, link, tmp_path)

    def receive(seq: int) -> None:
        link.put_transitions("seed-0", encode_transitions(synthetic_transitions(rng, batch=32, actor="seed-0", seq=seq)))
        learner.ingest()

    receive(0)
    learner.checkpoint()
    receive(1)

    def die_before_replacing_the_checkpoint(*_) -> None:
        raise SystemExit("killed between the two writes")

    monkeypatch.setattr("learner.learner.save_checkpoint", die_before_replacing_the_checkpoint)
    with pytest.raises(SystemExit):
        learner.checkpoint()  # the replay file is written, the process "dies" before checkpoint.pt is replaced
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.glob("replay-*.npz")) == ["replay-000001.npz", "replay-000002.npz"]
    resumed = Learner(cfg, LocalLink(), tmp_path)
    resumed.restore()
    assert len(resumed.replay) == resumed.replay.inserted == resumed.accepted == 32, "the pair, not the newer replay"
    resumed.checkpoint()
    assert [p.name for p in tmp_path.glob("replay-*.npz")] == ["replay-000002.npz"], "the orphan is replaced"
    assert load_checkpoint(tmp_path / "checkpoint.pt")["replay_file"] == "replay-000002.npz"


# --------------------------------------------------------------------------------------- learner crash


@dataclasses.dataclass
class CrashRun:
    """What a SIGKILLed learner, its --resume successor and the actor that kept running left behind."""

    cfg: LearnerConfig
    run_dir: Path
    snapshot: Path
    """checkpoint.pt and the replay file it names, as they were at the kill."""
    killed_log: Path
    """The killed learner's MCAP file, never finalized."""
    resumed_logs: list[Path]
    first_stats_resumed: dict[str, float]
    first_weights_resumed: bytes
    resumed_stderr: str
    resumed_code: int
    actor_code: int
    outage_s: float


@pytest.fixture(scope="module")
def crash(tmp_path_factory: pytest.TempPathFactory) -> Iterator[CrashRun]:
    base = tmp_path_factory.mktemp("crash")
    run_dir, snapshot = base / "run", base / "snapshot"
    snapshot.mkdir()
    zcfg = loopback("crash")
    # The observer listens and each learner connects to it as it starts, so the observer is there before the
    # resumed learner's first broadcast (a reconnecting peer could miss it).
    observer = free_tcp_endpoint()
    flags = ["--checkpoint-minutes", "0.05", "--save-replay", "--max-minutes", "5", "--zenoh.connect", observer]
    cfg = parse_cli(LearnerConfig, [*zenoh_flags(zcfg), *LEARNER_FLAGS, *flags, "--run-dir", str(run_dir)], "")
    processes = Processes(base)
    session = open_session(zcfg, "observer", listen=[observer], connect=[])
    keys = Keys(zcfg.namespace)
    stats, weights = StatsTap(session, keys.stats_learner), Tap(session, keys.weights)
    try:
        processes.start("learner", learner_command(run_dir, zcfg, *flags))
        processes.start("actor", actor_command(zcfg, "survivor"))
        ckpt = run_dir / "checkpoint.pt"
        wait_until(lambda: stats.latest().get("learner.updates", 0) >= 20 and ckpt.exists(), "updates and a checkpoint",
                   processes=processes)
        # Checkpoints come every 3 s and take a while with the replay: kill at whatever moment this is, even
        # between writing the replay file and the checkpoint that names it.
        time.sleep(1.3)
        processes.signal("learner", signal.SIGKILL)
        processes.wait("learner")
        killed_at = time.monotonic()
        shutil.copy(ckpt, snapshot / "checkpoint.pt")
        replay_name = load_checkpoint(ckpt)["replay_file"]
        shutil.copy(run_dir / replay_name, snapshot / replay_name)
        (killed_log,) = sorted((run_dir / "log").glob("log-*.mcap"))
        time.sleep(2.0)  # the actor goes on alone for a while
        checkpoint = load_checkpoint(snapshot / "checkpoint.pt")
        resumed_at = time.monotonic()
        processes.start("resumed", learner_command(run_dir, zcfg, *flags, "--resume"))
        wait_until(lambda: stats.decoded_since(resumed_at), "the resumed learner's stats", processes=processes)
        outage = time.monotonic() - killed_at
        first_stats = stats.decoded_since(resumed_at)[0]

        def trained_on_new_transitions() -> bool:
            latest = stats.latest()
            return (latest.get("learner.updates", 0) >= checkpoint["dqn"]["updates"] + 30
                    and latest["learner.transitions_accepted"] >= first_stats["learner.transitions_accepted"] + 160)

        wait_until(trained_on_new_transitions, "the resumed learner to train on new transitions", processes=processes)
        processes.signal("resumed", signal.SIGTERM)
        resumed_code = processes.wait("resumed")
        processes.signal("actor", signal.SIGTERM)
        actor_code = processes.wait("actor")
        yield CrashRun(
            cfg=cfg, run_dir=run_dir, snapshot=snapshot, killed_log=killed_log,
            resumed_logs=[p for p in sorted((run_dir / "log").glob("log-*.mcap")) if p != killed_log],
            first_stats_resumed=first_stats,
            first_weights_resumed=weights.since(resumed_at)[0], resumed_stderr=processes.stderr("resumed"),
            resumed_code=resumed_code, actor_code=actor_code, outage_s=outage,
        )  # fmt: skip
    finally:
        stats.close()
        weights.close()
        session.close()
        processes.close()


def test_resumed_learner_continues_model_optimizer_and_counters_from_the_last_checkpoint(crash: CrashRun) -> None:
    saved = load_checkpoint(crash.snapshot / "checkpoint.pt")
    updates, version, counters = saved["dqn"]["updates"], saved["weights_version"], saved["counters"]
    assert crash.resumed_code == 0
    assert f"resumed at update {updates}, weights v{version}" in crash.resumed_stderr
    first = crash.first_stats_resumed
    assert first["learner.updates"] >= updates and first["learner.weights_version"] >= version + 1
    assert first["learner.transitions_accepted"] >= counters["accepted"]
    # The first broadcast of the new process carries exactly the checkpoint's online weights.
    first_version, _, state_dict = decode_weights(crash.first_weights_resumed)
    assert first_version == version + 1
    assert all(torch.equal(state_dict[name], tensor) for name, tensor in saved["dqn"]["online"].items())
    final = load_checkpoint(crash.run_dir / "checkpoint.pt")
    assert final["dqn"]["updates"] > updates and final["counters"]["accepted"] > counters["accepted"]
    assert final["counters"]["minutes"] > counters["minutes"], "wall time accumulates across the restart"
    adam_steps = {int(s["step"]) for s in final["dqn"]["optimizer"]["state"].values()}
    assert adam_steps == {final["dqn"]["updates"]}, "Adam's moments went on from the checkpoint's"
    figure(f"learner SIGKILL right after a checkpoint: resumed at update {updates}, weights v{version}, "
           f"{counters['accepted']} transitions; {crash.outage_s:.1f} s from the kill to the resumed learner's "
           f"first stats")


def test_resumed_learner_restores_the_replay_with_its_priorities(crash: CrashRun) -> None:
    killed = load_checkpoint(crash.snapshot / "checkpoint.pt")
    saved = np.load(crash.snapshot / killed["replay_file"])
    assert json.loads(str(saved["meta"][()]))["inserted"] == killed["counters"]["accepted"], "one atomic pair"
    size = len(saved["priorities"])
    assert f"restored {size} replay transitions from {killed['replay_file']}" in crash.resumed_stderr
    assert crash.first_stats_resumed["learner.replay_size"] >= size
    final_checkpoint = load_checkpoint(crash.run_dir / "checkpoint.pt")
    final = np.load(crash.run_dir / final_checkpoint["replay_file"])
    items = [key for key in saved.files if key.startswith("item/")]
    assert len(items) == 11
    for key in items:
        assert np.array_equal(final[key][:size], saved[key]), key
    assert json.loads(str(final["meta"][()]))["inserted"] == final_checkpoint["counters"]["accepted"]
    assert [p.name for p in crash.run_dir.glob("replay-*.npz")] == [final_checkpoint["replay_file"]], "older ones gone"
    restored = Learner(crash.cfg, LocalLink(), crash.snapshot)
    restored.restore()
    assert np.array_equal(restored.replay.priorities[:size], saved["priorities"])


def test_the_actor_that_kept_running_reconnects_and_acts_with_the_new_weights(crash: CrashRun) -> None:
    version = load_checkpoint(crash.snapshot / "checkpoint.pt")["weights_version"]
    before = logged_batches(crash.killed_log)
    after = [b for path in crash.resumed_logs for b in logged_batches(path)]
    assert {b.incarnation for b in before} == {b.incarnation for b in after}, "the same actor process, never restarted"
    assert min(b.seq for b in after) > max(b.seq for b in before)
    assert any(b.policy_version > version for b in after), "it acted with the resumed learner's weights"
    assert missing_seqs([b.seq for b in after]) == 0, "what it buffered while alone arrived whole, in order"
    assert crash.actor_code == 0
    # Every batch 0 .. last was made by the actor; the final checkpoint counts those that reached replay.
    produced = (max(b.seq for b in after) + 1) * ACTOR_BATCH
    accepted = load_checkpoint(crash.run_dir / "checkpoint.pt")["counters"]["accepted"]
    figure(f"actor across the learner crash: same incarnation, reconnected by itself; {produced - accepted} of "
           f"{produced} transitions it produced never reached a surviving replay")


def test_mcap_log_of_a_killed_learner_reads_to_its_last_chunk_and_recovers(crash: CrashRun, tmp_path: Path) -> None:
    report = ReadReport()
    records = list(iter_log(crash.killed_log, report=report))
    assert crash.killed_log not in report.finalized and report.records == len(records) > 0
    clean = tmp_path / "recovered.mcap"
    done = subprocess.run([sys.executable, "-m", "learner.log", "recover", str(crash.killed_log), str(clean)],
                          cwd=REPO, capture_output=True, text=True, timeout=DEADLINE_S)
    assert done.returncode == 0, done.stderr
    again = ReadReport()
    assert [(r.kind, r.log_time) for r in iter_log(clean, report=again)] == [(r.kind, r.log_time) for r in records]
    assert again.clean and again.finalized == [clean]
    figure(f"MCAP after SIGKILL: {report.records} records readable, {report.bytes_unreadable} of "
           f"{report.bytes_total} bytes past the last complete chunk; recover wrote a clean file")


def test_mcap_log_of_a_terminated_learner_is_finalized(crash: CrashRun) -> None:
    assert crash.resumed_logs
    report = ReadReport()
    records = list(iter_log(crash.resumed_logs, report=report))
    assert any(r.kind == "transitions" for r in records)
    assert report.clean and report.finalized == crash.resumed_logs
    info = subprocess.run([sys.executable, "-m", "learner.log", "info", *map(str, crash.resumed_logs)],
                          cwd=REPO, capture_output=True, text=True, timeout=DEADLINE_S)
    assert info.returncode == 0 and "NOT finalized" not in info.stdout and "finalized" in info.stdout
