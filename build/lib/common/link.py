"""How an actor and the learner reach each other: over Zenoh, or in one process (serial mode).

Both ends carry the same wire-protocol bytes either way, so serial mode exercises the very codec and
validation path of a distributed run; only the carrier differs. Every queue is bounded.

The two ends are typed by :class:`ActorLink` and :class:`LearnerLink` (structural protocols: LocalLink is
both, ZenohActorLink and ZenohLearnerLink one each), so the learner never needs to know which carrier it
has: its end hands over ``(actor id, payload)`` pairs, the actor id taken from the key by the Zenoh end.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Protocol

import zenoh

from common.wire import Keys


class ActorLink(Protocol):
    """The actor end of a link."""

    def put_transitions(self, actor_id: str, payload: bytes) -> None:
        """Send one encoded transition batch."""

    def put_episode(self, actor_id: str, payload: bytes) -> None:
        """Send one encoded episode summary."""

    def take_weights(self) -> bytes | None:
        """The newest weights payload since the last call, or None."""

    def learner_alive(self) -> bool:
        """Whether a learner is there to send to."""


class LearnerLink(Protocol):
    """The learner end of a link. Every payload comes with the id of the actor that sent it: the one it
    gave (serial mode) or the one in its key (Zenoh); a key that names no actor gives the key itself, which
    is no valid actor id (common.wire.validate_actor_id), so the learner drops it as 'bad_actor_id'."""

    def take_transitions(self, limit: int) -> list[tuple[str, bytes]]:
        """Up to ``limit`` (actor id, transitions payload) pairs, oldest first."""

    def take_episodes(self, limit: int) -> list[tuple[str, bytes]]:
        """Up to ``limit`` (actor id, episode payload) pairs, oldest first."""

    def actor_events(self) -> list[tuple[str, bool]]:
        """(actor id, joined) for every actor that joined (True) or left (False) since the last call."""

    def put_weights(self, payload: bytes) -> None:
        """Broadcast a weights payload (and keep it for actors that join later)."""

    def put_stats(self, payload: bytes) -> None:
        """Publish the learner's stats payload."""

    @property
    def dropped(self) -> int:
        """Payloads dropped on overflow before the learner took them."""

    def close(self) -> None: ...

MAX_PENDING = 4096
"""Transition payloads (batches) a learner end holds before the oldest is dropped and counted."""
MAX_PENDING_BYTES = 256 * 2**20
"""... and the bytes it holds: payloads can be up to ~14 MB each, so a count alone does not bound memory."""


class _Mailbox:
    """The newest payload only (weights): older ones are superseded, never queued."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._payload: bytes | None = None

    def put(self, payload: bytes) -> None:
        with self._lock:
            self._payload = payload

    def take(self) -> bytes | None:
        with self._lock:
            payload, self._payload = self._payload, None
            return payload


class _Inbox:
    """A FIFO of (actor id, payload) bounded in count and bytes; overflow drops the oldest, counted."""

    def __init__(self, maxlen: int, max_bytes: int = MAX_PENDING_BYTES) -> None:
        self._items: deque[tuple[str, bytes]] = deque()
        self._maxlen = maxlen
        self._max_bytes = max_bytes
        self._bytes = 0
        self._lock = threading.Lock()
        self.dropped = 0

    def put(self, key: str, payload: bytes) -> None:
        with self._lock:
            self._items.append((key, payload))
            self._bytes += len(payload)
            while len(self._items) > self._maxlen or (self._bytes > self._max_bytes and len(self._items) > 1):
                self._bytes -= len(self._items.popleft()[1])
                self.dropped += 1

    def take(self, limit: int) -> list[tuple[str, bytes]]:
        with self._lock:
            out = [self._items.popleft() for _ in range(min(limit, len(self._items)))]
            self._bytes -= sum(len(payload) for _, payload in out)
            return out

    @property
    def bytes(self) -> int:
        return self._bytes

    def __len__(self) -> int:
        return len(self._items)


class LocalLink:
    """Serial mode: one actor end and one learner end in the same process. ``announce`` plays the part of an
    actor's liveliness token (serial mode announces its actor, so the learner counts it as alive)."""

    def __init__(self, max_pending: int = MAX_PENDING, max_bytes: int = MAX_PENDING_BYTES) -> None:
        self.transitions = _Inbox(max_pending, max_bytes)
        self.episodes = _Inbox(max_pending, max_bytes)
        self._weights = _Mailbox()
        self._events: deque[tuple[str, bool]] = deque()

    # actor end
    def put_transitions(self, actor_id: str, payload: bytes) -> None:
        self.transitions.put(actor_id, payload)

    def put_episode(self, actor_id: str, payload: bytes) -> None:
        self.episodes.put(actor_id, payload)

    def take_weights(self) -> bytes | None:
        return self._weights.take()

    def learner_alive(self) -> bool:
        return True

    def announce(self, actor_id: str) -> None:
        self._events.append((actor_id, True))

    # learner end
    def take_transitions(self, limit: int) -> list[tuple[str, bytes]]:
        return self.transitions.take(limit)

    def take_episodes(self, limit: int) -> list[tuple[str, bytes]]:
        return self.episodes.take(limit)

    def actor_events(self) -> list[tuple[str, bool]]:
        out = list(self._events)
        self._events.clear()
        return out

    def put_weights(self, payload: bytes) -> None:
        self._weights.put(payload)

    def put_stats(self, payload: bytes) -> None:
        pass

    @property
    def dropped(self) -> int:
        return self.transitions.dropped + self.episodes.dropped

    def close(self) -> None:
        pass


class ZenohActorLink:
    """The actor end over a Zenoh session: publishes under its own keys, holds its liveliness token,
    watches the learner's token and keeps the newest weights (asking the learner's queryable at start)."""

    def __init__(self, session: zenoh.Session, keys: Keys, actor_id: str) -> None:
        self.session = session
        self.keys = keys
        self.actor_id = actor_id
        self._weights = _Mailbox()
        self._alive = threading.Event()
        block = zenoh.CongestionControl.BLOCK
        self._transitions = session.declare_publisher(keys.transitions(actor_id), congestion_control=block)
        self._episodes = session.declare_publisher(keys.episodes(actor_id), congestion_control=block)
        self._token = session.liveliness().declare_token(keys.alive_actor(actor_id))
        self._weights_sub = session.declare_subscriber(keys.weights, lambda s: self._weights.put(s.payload.to_bytes()))
        self._learner_sub = session.liveliness().declare_subscriber(keys.alive_learner, self._on_learner, history=True)

    def _on_learner(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._alive.set()
            threading.Thread(target=self.fetch_latest, daemon=True).start()
        else:
            self._alive.clear()

    def fetch_latest(self, timeout: float = 2.0) -> bool:
        """Ask the learner's queryable for the newest weights (a late joiner's first weights)."""
        for reply in self.session.get(self.keys.weights_latest, timeout=timeout):
            if reply.ok is not None:
                self._weights.put(reply.ok.payload.to_bytes())
                return True
        return False

    def put_transitions(self, actor_id: str, payload: bytes) -> None:
        self._transitions.put(payload)

    def put_episode(self, actor_id: str, payload: bytes) -> None:
        self._episodes.put(payload)

    def take_weights(self) -> bytes | None:
        return self._weights.take()

    def learner_alive(self) -> bool:
        return self._alive.is_set()

    def close(self) -> None:
        for entity in (self._learner_sub, self._weights_sub, self._token, self._episodes, self._transitions):
            entity.undeclare()


class ZenohLearnerLink:
    """The learner end over a Zenoh session: subscribes to every actor's keys (callbacks only enqueue
    bytes), watches actors' liveliness, publishes weights and stats and answers `weights/latest`."""

    def __init__(self, session: zenoh.Session, keys: Keys, max_pending: int = MAX_PENDING) -> None:
        self.session = session
        self.keys = keys
        self.transitions = _Inbox(max_pending)
        self.episodes = _Inbox(max_pending)
        self._events: deque[tuple[str, bool]] = deque()
        self._events_lock = threading.Lock()
        self._latest: bytes | None = None
        # Weights are superseded by the next version (late joiners ask weights/latest): never let a frozen
        # actor's full queue block the learner on them.
        self._weights_pub = session.declare_publisher(keys.weights, congestion_control=zenoh.CongestionControl.DROP)
        self._stats_pub = session.declare_publisher(keys.stats_learner)
        self._subs = [
            session.declare_subscriber(keys.transitions_all, lambda s: self.transitions.put(self._sender(s), s.payload.to_bytes())),
            session.declare_subscriber(keys.episodes_all, lambda s: self.episodes.put(self._sender(s), s.payload.to_bytes())),
            session.liveliness().declare_subscriber(keys.alive_actor_all, self._on_actor, history=True),
        ]
        self._queryable = session.declare_queryable(keys.weights_latest, self._on_query)
        self._token = session.liveliness().declare_token(keys.alive_learner)

    def _sender(self, sample: zenoh.Sample) -> str:
        """The actor id in the sample's key; the key itself (never a valid actor id) if it names none."""
        key = str(sample.key_expr)
        try:
            return self.keys.actor_from_key(key)
        except ValueError:
            return key

    def _on_actor(self, sample: zenoh.Sample) -> None:
        try:
            actor = self.keys.actor_from_key(sample.key_expr)
        except ValueError:
            return
        with self._events_lock:
            self._events.append((actor, sample.kind == zenoh.SampleKind.PUT))

    def _on_query(self, query: zenoh.Query) -> None:
        latest = self._latest
        if latest is not None:
            query.reply(query.key_expr, latest)

    def take_transitions(self, limit: int) -> list[tuple[str, bytes]]:
        return self.transitions.take(limit)

    def take_episodes(self, limit: int) -> list[tuple[str, bytes]]:
        return self.episodes.take(limit)

    def actor_events(self) -> list[tuple[str, bool]]:
        with self._events_lock:
            out = list(self._events)
            self._events.clear()
        return out

    def put_weights(self, payload: bytes) -> None:
        self._latest = payload
        self._weights_pub.put(payload)

    def put_stats(self, payload: bytes) -> None:
        self._stats_pub.put(payload)

    @property
    def dropped(self) -> int:
        return self.transitions.dropped + self.episodes.dropped

    def close(self) -> None:
        for entity in (self._token, self._queryable, *self._subs, self._stats_pub, self._weights_pub):
            entity.undeclare()
