"""The secured multi-host deployment (deploy/): certificates, configs, the Python router as a process, and
learner and actors reaching each other only through it over mutual TLS + user/password, behind the ACL.

Everything runs on 127.0.0.1: the router is `python deploy/router.py` in a subprocess on a free port, the
sessions are opened with common.zenoh_session.open_session from the generated client configs.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import queue
import signal
import stat
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest
import torch
import zenoh
from cryptography import x509

from common import wire
from common.config import LearnerConfig, ZenohConfig
from common.link import ZenohActorLink, ZenohLearnerLink
from common.model import DTQN, model_to_dict
from common.wire import Keys
from common.zenoh_session import ZenohSessionError, free_tcp_endpoint, open_session, zenoh_config
from deploy.make_certs import make_certs
from deploy.make_configs import Deployment, default_router_text, make_deployment

REPO = Path(__file__).resolve().parent.parent
NS = "haven/deploy-test"
DEADLINE = 15.0  # only bounds a hang, never asserts speed
PICKLERS = ("pickle", "cPickle", "dill", "marshal", "shelve", "joblib")
T = TypeVar("T")


def wait_for(probe: Callable[[], T], what: str, timeout: float = DEADLINE) -> T:
    """Poll ``probe`` until it returns something truthy; fail after ``timeout`` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = probe()
        if value:
            return value
        time.sleep(0.01)
    pytest.fail(f"timed out waiting for {what}")


def free_port() -> int:
    return int(free_tcp_endpoint().rsplit(":", 1)[1])


def read_config(path: Path) -> dict[str, Any]:
    """A generated config as a dict (the files are JSON behind `//` comment lines)."""
    return json.loads("".join(line for line in path.read_text().splitlines(True) if not line.startswith("//")))


def write_config(path: Path, config: dict[str, Any]) -> Path:
    path.write_text(json.dumps(config))
    return path


def client(path: Path, role: str, **kwargs: Any) -> zenoh.Session:
    return open_session(ZenohConfig(namespace=NS, mode="client", config_file=str(path)), role, **kwargs)


class Router:
    """`python deploy/router.py` as a child process; ready once it prints its "listening" line."""

    def __init__(self, config: Path, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(REPO / "deploy" / "router.py"), "--config", str(config), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        )  # fmt: skip
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=lambda: [lines.put(line) for line in self.proc.stdout], daemon=True).start()
        end = time.monotonic() + DEADLINE
        try:
            # Zenoh's own log lines go to stdout too: skip to the banner.
            while not (line := lines.get(timeout=max(end - time.monotonic(), 0.0))).startswith("router "):
                pass
        except queue.Empty:
            self.proc.kill()
            pytest.fail(f"the router did not come up: {self.proc.communicate()[1]}")
        self.banner = line

    def stop(self) -> int:
        """SIGTERM, as an operator's Ctrl-C or systemd would; returns the exit code."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=DEADLINE)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            return -1


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Deployment:
    return make_deployment(tmp_path_factory.mktemp("deploy"), ["hostb", "hostc"], namespace=NS, port=free_port())


@pytest.fixture(scope="module")
def router(deployment: Deployment) -> Iterator[Router]:
    router = Router(deployment.router_config)
    yield router
    assert router.stop() == 0, "the router did not shut down cleanly on SIGTERM"


@pytest.fixture
def learner_link(deployment: Deployment, router: Router) -> Iterator[ZenohLearnerLink]:
    session = client(deployment.learner_config, "learner")
    link = ZenohLearnerLink(session, Keys(NS))
    yield link
    link.close()
    session.close()


@pytest.fixture
def actor_links(deployment: Deployment, router: Router) -> Iterator[dict[str, ZenohActorLink]]:
    """An actor link per actor user, with actor id `<user>-0`."""
    sessions, links = [], {}
    for user, path in deployment.actor_configs.items():
        session = client(path, "actor")
        sessions.append(session)
        links[user] = ZenohActorLink(session, Keys(NS), f"{user}-0")
    yield links
    for link in links.values():
        link.close()
    for session in sessions:
        session.close()


def transitions_payload(actor: str, seq: int) -> bytes:
    batch = wire.synthetic_transitions(np.random.default_rng(seq), batch=8, actor=actor, seq=seq)
    return wire.encode_transitions(batch)


def weights_payload(version: int) -> bytes:
    torch.manual_seed(version)
    net = DTQN()
    return wire.encode_weights(version, model_to_dict(net.cfg), net.state_dict())


# ------------------------------------------------------------------------------------- certificates, configs


def test_certificates_chain_to_the_ca_and_keys_are_private(tmp_path: Path) -> None:
    paths = make_certs(tmp_path, ["learner", "hostb"], ["127.0.0.1", "router.lan"])
    ca = x509.load_pem_x509_certificate(paths.ca.read_bytes())
    router_cert = x509.load_pem_x509_certificate(paths.router.read_bytes())
    router_cert.verify_directly_issued_by(ca)
    sans = router_cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
    assert sans.get_values_for_type(x509.DNSName) == ["router.lan"]
    for name, (cert_path, key_path) in paths.clients.items():
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value == name
        assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
    assert stat.S_IMODE(paths.ca_key.stat().st_mode) == stat.S_IMODE(paths.router_key.stat().st_mode) == 0o600
    # Adding a client later keeps the CA, so certificates already handed out stay valid.
    ca_bytes = paths.ca.read_bytes()
    assert make_certs(tmp_path, ["hostc"]).ca.read_bytes() == ca_bytes
    assert make_certs(tmp_path, ["hostc"], new_ca=True).ca.read_bytes() != ca_bytes


@pytest.mark.parametrize("clients", [["a/b"], ["router"], ["x", "x"], [""]])
def test_bad_client_names_are_rejected(tmp_path: Path, clients: list[str]) -> None:
    with pytest.raises(ValueError):
        make_certs(tmp_path, clients)


@pytest.mark.parametrize("actors", [["host-b"], ["learner"], ["b", "b"], ["a b"]])
def test_bad_actor_users_are_rejected(tmp_path: Path, actors: list[str]) -> None:
    with pytest.raises(ValueError):
        make_deployment(tmp_path, actors)
    assert not (tmp_path / "router.json5").exists()


def test_generated_configs_load_are_loopback_tls_only_and_keep_secrets_private(deployment: Deployment) -> None:
    paths = [deployment.router_config, deployment.learner_config, *deployment.actor_configs.values()]
    for path in paths:
        config = zenoh.Config.from_file(str(path))  # zenoh itself accepts every file
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
        assert json.loads(config.get_json("scouting/gossip/enabled")) is False
        assert json.loads(config.get_json("transport/link/protocols")) == ["tls"]
    router_cfg = read_config(deployment.router_config)
    assert router_cfg["listen"]["endpoints"] == [deployment.endpoint]
    assert deployment.endpoint.startswith("tls/127.0.0.1:")
    assert router_cfg["access_control"]["default_permission"] == "deny"
    for path in [deployment.credentials, deployment.learner_config, *deployment.actor_configs.values()]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, f"{path.name} holds a password"
    passwords = dict(line.split(":", 1) for line in deployment.credentials.read_text().split())
    assert set(passwords) == {"learner", "hostb", "hostc"}
    hostb = read_config(deployment.actor_configs["hostb"])
    assert hostb["transport"]["auth"]["usrpwd"]["password"] == passwords["hostb"]


def test_shipped_router_config_is_the_generated_default() -> None:
    shipped = REPO / "deploy" / "router.json5"
    assert shipped.read_text() == default_router_text(), (
        "deploy/router.json5 drifted: python deploy/make_configs.py && cp deploy/secrets/router.json5 deploy/"
    )
    config = zenoh.Config.from_file(str(shipped))
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("listen/endpoints")) == ["tls/127.0.0.1:7447"]


# ------------------------------------------------------------------------------------------ through the router


def test_learner_and_actor_exchange_transitions_and_weights_over_tls(
    learner_link: ZenohLearnerLink, actor_links: dict[str, ZenohActorLink]
) -> None:
    actor = actor_links["hostb"]
    learner_link.put_weights(weights_payload(1))
    wait_for(actor.learner_alive, "the actor to see the learner's liveliness token")
    assert ("hostb-0", True) in wait_for(learner_link.actor_events, "the learner to see the actor join")

    # The put may precede the router's route to the actor's subscriber; a joiner then asks weights/latest.
    def first_weights() -> bytes | None:
        return actor.take_weights() or (actor.fetch_latest(timeout=1.0) and actor.take_weights()) or None

    version, model, state_dict = wire.decode_weights(wait_for(first_weights, "the first weights"))
    assert version == 1 and model == model_to_dict(DTQN().cfg)
    DTQN().load_state_dict(state_dict)

    # A put before the router has told the actor about the learner's subscriber is lost: resend until one lands.
    def deliver() -> list[tuple[str, bytes]]:
        actor.put_transitions("hostb-0", transitions_payload("hostb-0", 0))
        return learner_link.take_transitions(10)

    actor_id, payload = wait_for(deliver, "a transition batch at the learner")[0]  # the link names the sender
    batch = wire.decode_transitions(payload, history=3, expected_actor=actor_id)
    assert actor_id == "hostb-0" and batch.size == 8

    def broadcast() -> bytes | None:
        learner_link.put_weights(weights_payload(2))  # repeated for the same reason as the first weights
        time.sleep(0.05)
        return actor.take_weights()

    assert wire.decode_weights(wait_for(broadcast, "the broadcast weights"))[0] == 2


@dataclasses.dataclass
class Forgery:
    forged_transitions: int
    """Batches the learner received on hostb's key that hostc sent."""
    forged_weights: int
    """Weights payloads hostb received that hostc sent."""


def forge(learner_session: zenoh.Session, hostb: zenoh.Session, hostc: zenoh.Session) -> Forgery:
    """hostc publishes on the weights key and on hostb's transitions key, then (same session, so later on
    the same route) on its own key; once its own batch has arrived, anything forged would have too. Then
    the learner publishes weights: hostb receives everything from the router in order on one link."""
    keys = Keys(NS)
    hostb_weights = hostb.declare_subscriber(keys.weights)  # a FIFO: keeps every sample, unlike the link
    learner = ZenohLearnerLink(learner_session, keys)
    received: list[tuple[str, bytes]] = []
    try:

        def attempt() -> bool:
            hostc.put(keys.weights, b"forged weights")
            hostc.put(keys.transitions("hostb-0"), b"forged")
            hostc.put(keys.transitions("hostc-0"), b"own")
            received.extend(learner.take_transitions(1000))
            return any(payload == b"own" for _, payload in received)

        wait_for(attempt, "hostc's batch on its own key")
        received.extend(learner.take_transitions(1000))
        forged_transitions = sum(1 for actor, p in received if p == b"forged" and actor == "hostb-0")

        def genuine_arrives() -> zenoh.Sample | None:
            learner.put_weights(b"genuine weights")  # repeated: the first may precede the route to hostb
            time.sleep(0.005)
            return hostb_weights.try_recv()

        forged_weights = 0
        while (sample := wait_for(genuine_arrives, "weights at hostb")).payload.to_bytes() != b"genuine weights":
            forged_weights += sample.payload.to_bytes() == b"forged weights"
        return Forgery(forged_transitions, forged_weights)
    finally:
        hostb_weights.undeclare()
        learner.close()


def test_acl_drops_an_actor_publishing_as_another_actor_or_as_the_learner(
    deployment: Deployment, router: Router
) -> None:
    sessions = [client(deployment.learner_config, "learner")]
    sessions += [client(deployment.actor_configs[user], "actor") for user in ("hostb", "hostc")]
    try:
        assert forge(*sessions) == Forgery(forged_transitions=0, forged_weights=0)
    finally:
        for session in sessions:
            session.close()


def test_the_same_forgeries_arrive_through_a_router_without_acl(deployment: Deployment, tmp_path: Path) -> None:
    """The control for the test above: it would catch a forgery if the ACL let one through."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = read_config(deployment.router_config)
    config["listen"]["endpoints"] = [endpoint]
    config["access_control"]["enabled"] = False
    open_router = Router(write_config(tmp_path / "open.json5", config))
    sessions = [client(deployment.learner_config, "learner", connect=[endpoint])]
    sessions += [client(deployment.actor_configs[u], "actor", connect=[endpoint]) for u in ("hostb", "hostc")]
    try:
        forgery = forge(*sessions)
        assert forgery.forged_transitions > 0 and forgery.forged_weights > 0
    finally:
        for session in sessions:
            session.close()
        assert open_router.stop() == 0


def _wrong_password(c: dict[str, Any]) -> None:
    c["transport"]["auth"]["usrpwd"]["password"] += "x"


def _unknown_user(c: dict[str, Any]) -> None:
    c["transport"]["auth"]["usrpwd"]["user"] = "mallory"


def _no_password(c: dict[str, Any]) -> None:
    del c["transport"]["auth"]


def _no_client_certificate(c: dict[str, Any]) -> None:
    tls = c["transport"]["link"]["tls"]
    del tls["connect_certificate"], tls["connect_private_key"]
    tls["enable_mtls"] = False


def _certificate_from_another_ca(c: dict[str, Any], other_ca: Path) -> None:
    tls = c["transport"]["link"]["tls"]
    tls["connect_certificate"] = str(other_ca / "hostb.pem")
    tls["connect_private_key"] = str(other_ca / "hostb-key.pem")


def _plain_tcp(c: dict[str, Any]) -> None:
    c["connect"]["endpoints"] = [e.replace("tls/", "tcp/") for e in c["connect"]["endpoints"]]
    c["transport"]["link"]["protocols"] = ["tcp"]


@pytest.mark.parametrize(
    "spoil",
    [_wrong_password, _unknown_user, _no_password, _no_client_certificate, _certificate_from_another_ca, _plain_tcp],
)
def test_bad_credentials_fail_to_open(
    spoil: Callable[..., None], deployment: Deployment, router: Router, tmp_path: Path
) -> None:
    """A client the router refuses gets no session at all: zenoh.open fails (after the TLS handshake or the
    user/password exchange) and open_session raises ZenohSessionError."""
    config = read_config(deployment.actor_configs["hostb"])
    if spoil is _certificate_from_another_ca:
        spoil(config, make_certs(tmp_path / "other", ["hostb"]).ca.parent)
    else:
        spoil(config)
    with pytest.raises(ZenohSessionError, match="cannot open"):
        client(write_config(tmp_path / "spoiled.json5", config), "actor").close()
    client(deployment.actor_configs["hostb"], "actor").close()  # the unspoiled config still opens


# ---------------------------------------------------------------------------------------------- the launcher


def test_router_launcher_rejects_a_non_router_config_and_a_busy_port(
    deployment: Deployment, router: Router, tmp_path: Path
) -> None:
    peer = read_config(deployment.router_config) | {"mode": "peer"}
    result = subprocess.run(
        [sys.executable, "deploy/router.py", "--config", str(write_config(tmp_path / "peer.json5", peer))],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2 and "mode" in result.stderr
    busy = subprocess.run(
        [sys.executable, "deploy/router.py", "--config", str(deployment.router_config)],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert busy.returncode == 1 and "did not open" in busy.stderr
    assert "warning" not in busy.stderr  # the generated config is fully secured


def test_router_launcher_warns_about_an_unsecured_config(tmp_path: Path) -> None:
    from deploy.router import load_router_config, security_warnings

    bare = write_config(tmp_path / "bare.json5", {"mode": "router", "listen": {"endpoints": ["tcp/127.0.0.1:0"]}})
    warnings = " | ".join(security_warnings(load_router_config(str(bare))))
    for expected in ("without TLS", "no user/password", "access control is disabled", "multicast", "gossip"):
        assert expected in warnings


def _thread_taking_sigterm(pid: int) -> int | None:
    """A thread of process ``pid`` other than its main one that does not block SIGTERM, or None."""
    for task in sorted(Path(f"/proc/{pid}/task").iterdir()):
        status = dict(line.split(":\t", 1) for line in (task / "status").read_text().splitlines() if ":\t" in line)
        if int(task.name) != pid and not int(status["SigBlk"], 16) & (1 << (signal.SIGTERM - 1)):
            return int(task.name)
    return None


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux's /proc to pick a thread")
def test_a_router_ends_on_a_sigterm_that_one_of_zenohs_threads_takes(deployment: Deployment, tmp_path: Path) -> None:
    """The kernel may hand a process's SIGTERM to any thread that does not block it; Python runs its handler
    in the main thread only when that thread wakes, so the router must not sleep in one untimed wait."""
    import ctypes

    tgkill = getattr(ctypes.CDLL(None, use_errno=True), "tgkill", None)
    if tgkill is None:
        pytest.skip("this libc has no tgkill")
    config = read_config(deployment.router_config)
    config["listen"]["endpoints"] = [f"tls/127.0.0.1:{free_port()}"]  # the module's router holds the usual port
    router = Router(write_config(tmp_path / "router.json5", config))
    tid = _thread_taking_sigterm(router.proc.pid)
    if tid is None:
        router.stop()
        pytest.skip("every thread of the router blocks SIGTERM")
    assert tgkill(router.proc.pid, tid, signal.SIGTERM) == 0, ctypes.get_errno()
    try:
        assert router.proc.wait(timeout=DEADLINE) == 0
    finally:
        router.stop()


def test_router_close_is_bounded_so_a_signal_always_ends_the_process() -> None:
    """Zenoh's close can stall on a link (eclipse-zenoh/zenoh#1267); the router then exits anyway, saying so."""
    from deploy.router import close_within

    session = zenoh.open(zenoh_config(ZenohConfig(endpoint=free_tcp_endpoint()), "learner"))
    assert close_within(session, DEADLINE) is None
    assert session.is_closed()

    release = threading.Event()

    class StalledSession:  # a real session cannot be made to stall on demand; this one's close never returns
        def close(self) -> None:
            release.wait()

    try:
        assert close_within(StalledSession(), 0.05) == "the session did not close within 0.05 s"
    finally:
        release.set()
    bad = subprocess.run(
        [sys.executable, "deploy/router.py", "--config", "unused.json5", "--close-timeout", "0"],
        cwd=REPO, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert bad.returncode == 2 and "--close-timeout must be positive" in bad.stderr


# ------------------------------------------------------------------------------------------------ safe defaults


def test_a_plain_learner_listens_on_loopback_only() -> None:
    config = zenoh_config(LearnerConfig().zenoh, "learner")
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7457"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False


def test_nothing_received_is_unpickled() -> None:
    """Every torch.load passes weights_only=True, every np.load allow_pickle=False, and no pickle-family
    module is imported by the code that handles the wire, checkpoints or logs."""
    unsafe = []
    for path in sorted((p for d in ("common", "learner", "actors") for p in (REPO / d).rglob("*.py"))):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            where = f"{path.relative_to(REPO)}:{getattr(node, 'lineno', '?')}"
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) else [])
                if any(n and n.split(".")[0] in PICKLERS for n in names):
                    unsafe.append(f"{where} imports {names}")
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                kwargs = {k.arg: k.value for k in node.keywords}
                call = ast.unparse(node.func)

                def is_const(name: str, value: bool) -> bool:
                    return isinstance(kwargs.get(name), ast.Constant) and kwargs[name].value is value

                if call == "torch.load" and not is_const("weights_only", True):
                    unsafe.append(f"{where} torch.load without weights_only=True")
                if call in ("np.load", "numpy.load") and not is_const("allow_pickle", False):
                    unsafe.append(f"{where} np.load without allow_pickle=False")
    assert not unsafe, unsafe


# ------------------------------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_learner_and_actors_processes_train_through_the_router(
    deployment: Deployment, router: Router, tmp_path: Path
) -> None:
    """`python -m learner` and `python -m actors` on "different hosts" (separate processes, own credentials)."""
    run_dir = tmp_path / "run"
    fast = ["--env.world.max-steps", "200"]
    actors = subprocess.Popen(
        [sys.executable, "-m", "actors", "--train", "--namespace", NS, "--actor-id", "hostb", "--publish-batch", "16", *fast,
         "--zenoh.config-file", str(deployment.actor_configs["hostb"])],
        cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        learner = subprocess.run(
            [sys.executable, "-m", "learner", "--namespace", NS, "--zenoh.config-file", str(deployment.learner_config),
             "--run-dir", str(run_dir), "--max-updates", "3", "--replay.min-size", "16", "--dqn.batch-size", "16",
             "--replay.samples-per-insert", "4", "--replay.capacity", "2000", "--publish-every", "2",
             "--progress-seconds", "1", "--demos.route-episodes", "0",
             "--actor.env.world.max-steps", "200"],
            cwd=REPO, capture_output=True, text=True, timeout=150,
        )  # fmt: skip
    finally:
        actors.send_signal(signal.SIGTERM)
        try:
            actors_err = actors.communicate(timeout=30)[1]
        except subprocess.TimeoutExpired:
            actors.kill()
            actors_err = actors.communicate()[1]
    assert learner.returncode == 0, learner.stderr[-3000:]
    assert actors.returncode == 0, actors_err[-3000:]
    assert "actor hostb-0 joined" in learner.stderr
    from learner.metrics import read_metrics

    metrics = {name: rows[-1][2] for name, rows in read_metrics(run_dir).items()}
    assert metrics["learner/updates"] >= 3
    assert metrics["learner/transitions_accepted"] >= 16
    assert metrics["learner/dropped"] == 0
    assert (run_dir / "checkpoint.pt").exists()

