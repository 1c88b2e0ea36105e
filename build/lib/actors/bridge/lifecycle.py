"""How a bridge process runs, whatever its transport: until Ctrl-C, SIGTERM, --max-periods or (with --sim)
the simulated robot's episode end; then everything is closed in order and the counters logged."""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from typing import Any, Protocol


class RunningBridge(Protocol):
    stats: dict[str, Any]

    def run(self, stop: threading.Event, max_periods: int) -> dict[str, Any]: ...

    def close(self) -> None: ...


def serve(
    bridge: RunningBridge,
    max_periods: int,
    robot: Callable[[threading.Event], None] | None,
    close: Callable[[], None],
    log: logging.Logger,
) -> int:
    """Run ``bridge`` (and ``robot(stop)`` in a thread, when given) until stopped; then close the bridge, join
    the robot, call ``close`` (sessions, nodes) and log the bridge's counters. Returns the exit code, 0."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())  # a service manager's stop also stops the robot
    sim_thread = None
    if robot is not None:

        def run_robot() -> None:
            try:
                robot(stop)
            finally:
                stop.set()  # the episode is over: stop the bridge too

        sim_thread = threading.Thread(target=run_robot, name="sim-robot", daemon=True)
        sim_thread.start()
    try:
        stats = bridge.run(stop, max_periods)
    except KeyboardInterrupt:
        stats = bridge.stats
    finally:
        stop.set()
        bridge.close()
        if sim_thread is not None:
            sim_thread.join(timeout=5.0)
        close()
    log.info("bridge: stopped; %s", dict(sorted(stats.items())))
    return 0
