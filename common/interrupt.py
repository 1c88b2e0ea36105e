"""Ctrl-C and SIGTERM as a KeyboardInterrupt that a C callback cannot lose.

pymunk calls the world's Python callbacks (the agent's velocity_func, the contact pre_solve) through cffi,
which prints and drops any exception they raise: a KeyboardInterrupt raised there would be lost (with a
traceback on stderr) and the run would go on. So a signal that lands inside one of those callbacks is only
remembered, and the loop's next `check()` raises it; anywhere else it raises at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Iterator
from types import FrameType


class Interrupts:
    """Whether SIGINT or SIGTERM arrived while `interrupts()` was active."""

    def __init__(self) -> None:
        self.received = False

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.received = True
        if not _in_pymunk_callback(frame):
            raise KeyboardInterrupt

    def check(self) -> None:
        """Raise KeyboardInterrupt if a signal arrived (call it between units of work)."""
        if self.received:
            raise KeyboardInterrupt


_PYMUNK_CALLBACKS = os.path.join("pymunk", "_callbacks.py")


def _in_pymunk_callback(frame: FrameType | None) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.endswith(_PYMUNK_CALLBACKS):
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def interrupts() -> Iterator[Interrupts]:
    """While active, SIGINT and SIGTERM raise KeyboardInterrupt and are remembered; the previous handlers
    come back afterwards. A SIGINT the process was started ignoring (a shell's background job) stays
    ignored, as Python itself leaves it."""
    state = Interrupts()
    previous = {
        sig: signal.signal(sig, state._on_signal)
        for sig in (signal.SIGINT, signal.SIGTERM)
        if signal.getsignal(sig) is not signal.SIG_IGN
    }
    try:
        yield state
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
