"""The one place that builds Zenoh configs and opens sessions (SPEC section 4, default configuration).

Without a config file: peer mode; the ``learner`` role listens on ``ZenohConfig.endpoint`` (and also
connects to ``ZenohConfig.connect``, e.g. a router); every other role listens nowhere and connects to
``ZenohConfig.connect`` if set, else to the endpoint. Multicast and gossip scouting are off, so sessions
only ever meet the endpoints named here (no accidental cross-talk with other Zenoh users on the LAN).
In client mode nobody listens and every role connects (to ``connect`` or else the endpoint).
With ``config_file`` set, that JSON5 file decides everything (mode, endpoints, scouting, TLS, ACL); the
only overrides applied on top are explicit ``listen=`` / ``connect=`` arguments to :func:`open_session`.

Notes on the zenoh 1.x Python API (eclipse-zenoh 1.10), checked on this machine:

- ``Config.insert_json5(key, value)`` takes a JSON5 *string*: pass ``json.dumps(value)``. Keys are paths
  such as ``"listen/endpoints"`` and ``"scouting/gossip/enabled"``. A malformed endpoint raises ZError.
- The default peer config listens on ``tcp/[::]:0`` (all interfaces); actors here set ``listen`` to [].
- A peer whose connect endpoint is down still opens (after ~0.5 s) and keeps retrying in the background;
  a client with no reachable router fails at open. A busy listen port fails at open. All raise ZError,
  re-raised here as :class:`ZenohSessionError` with the role and endpoints in the message.
- Opening is not the same as being connected, and a declaration is not instantly known to the other
  side: wait with :func:`wait_for_peer`, and for a publisher poll ``publisher.matching_status.matching``
  (the MatchingStatus object itself is always truthy). A put with no matching subscriber yet is lost; late
  joiners get weights from the ``weights/latest`` queryable via ``session.get``.
- ``session.put``/publishers default to ``CongestionControl.DROP``: samples can be silently dropped under
  load. Transitions and weights should be published with ``congestion_control=CongestionControl.BLOCK``.
- Callback subscribers/queryables run on Zenoh threads holding the GIL and live on in the background
  until ``undeclare()`` or session close, even if the Python object is dropped; channel-handler ones
  (the default FIFO) are undeclared when garbage collected. Keep callbacks short (enqueue the bytes,
  decode elsewhere). A full ``FifoChannel`` blocks Zenoh's receive path; ``RingChannel`` drops the oldest.
- ``sample.payload`` is a ``ZBytes`` without the buffer protocol: use ``.to_bytes()``.
- A queryable must reply on a key that intersects the query (``query.reply(query.key_expr, payload)``);
  a reply on another key is dropped. ``session.get(..., timeout=s)`` returns an iterable of replies that
  ends at the timeout or once all queryables answered; check ``reply.ok`` (None for an error reply).
- ``session.liveliness().declare_subscriber(key, history=True)`` also reports tokens already alive.
  A token's DELETE arrives on ``undeclare()`` or session close; a crashed peer's only after the lease
  (10 s by default). Declaring two tokens on one key from one session can leave one behind
  (eclipse-zenoh/zenoh#1617): one token per actor id.
"""

from __future__ import annotations

import json
import re
import socket
import time
from collections.abc import Sequence

import zenoh

from common.config import ZenohConfig

LEARNER_ROLE = "learner"
MODES = ("peer", "client")


class ZenohSessionError(RuntimeError):
    """A Zenoh config that does not build or a session that does not open (the message says which)."""


def zenoh_config(
    zcfg: ZenohConfig,
    role: str,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Config:
    """Build the zenoh.Config for ``role`` from ``zcfg`` (see the module docstring for the rules).

    ``listen`` / ``connect``, when given, replace the endpoint lists the rules would choose.
    Raises ZenohSessionError for an unknown mode, an empty role, an unreadable file or a bad endpoint.
    """
    if not isinstance(role, str) or not role:
        raise ZenohSessionError(f"role must be a non-empty string, got {role!r}")
    try:
        if zcfg.config_file:
            config = zenoh.Config.from_file(zcfg.config_file)
        else:
            if zcfg.mode not in MODES:
                raise ZenohSessionError(f"Zenoh mode {zcfg.mode!r} is not one of {MODES}")
            if not zcfg.endpoint:
                raise ZenohSessionError("the Zenoh endpoint is empty; expected e.g. tcp/127.0.0.1:7457")
            listens_here = role == LEARNER_ROLE and zcfg.mode == "peer"
            config = zenoh.Config()
            config.insert_json5("mode", json.dumps(zcfg.mode))
            config.insert_json5("scouting/multicast/enabled", "false")
            config.insert_json5("scouting/gossip/enabled", "false")
            config.insert_json5("listen/endpoints", json.dumps([zcfg.endpoint] if listens_here else []))
            default_connect = list(zcfg.connect) if listens_here else list(zcfg.connect) or [zcfg.endpoint]
            config.insert_json5("connect/endpoints", json.dumps(default_connect))
        if listen is not None:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect is not None:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except zenoh.ZError as exc:
        source = f"config file {zcfg.config_file!r}" if zcfg.config_file else f"endpoint {zcfg.endpoint!r}"
        raise ZenohSessionError(f"invalid Zenoh configuration for role {role!r} ({source}): {_one_line(exc)}") from None
    return config


def open_session(
    zcfg: ZenohConfig,
    role: str,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Session:
    """Open a Zenoh session for ``role`` ("learner" listens, anything else connects); close it when done.

    Raises ZenohSessionError when the config is invalid or the session cannot open (e.g. the learner's
    port is taken, or a client finds no router).
    """
    config = zenoh_config(zcfg, role, listen=listen, connect=connect)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = (
            f"listen={config.get_json('listen/endpoints')} connect={config.get_json('connect/endpoints')}"
        )
        raise ZenohSessionError(f"cannot open the Zenoh session for role {role!r} ({where}): {_one_line(exc)}") from None


def _one_line(exc: Exception) -> str:
    """Zenoh's message on one line (a JSON5 parse error spans several) without its Rust source location."""
    return re.sub(r"\s+at \S+\.rs:\d+", "", " ".join(str(exc).split()))


def wait_for_peer(session: zenoh.Session, timeout: float = 5.0) -> bool:
    """Wait until ``session`` is connected to at least one peer or router; False after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        info = session.info
        if info.peers_zid() or info.routers_zid():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/HOST:PORT`` endpoint on a port that was free a moment ago (for tests and benches)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"tcp/{host}:{port}"
