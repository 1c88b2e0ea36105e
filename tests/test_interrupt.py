"""common.interrupt: a Ctrl-C that lands inside a pymunk callback still stops the loop, with no traceback."""

from __future__ import annotations

import os
import signal

import pymunk
import pytest

from common.interrupt import interrupts


def _space_whose_step_signals(sig: int) -> pymunk.Space:
    """A real space whose body's velocity callback (called through cffi, as the world's agent is) sends
    `sig` to this process, so the handler runs inside the callback."""
    space = pymunk.Space()
    body = pymunk.Body(1.0, 1.0)
    space.add(body, pymunk.Circle(body, 0.1))

    def velocity(b: pymunk.Body, gravity: pymunk.Vec2d, damping: float, dt: float) -> None:
        os.kill(os.getpid(), sig)
        pymunk.Body.update_velocity(b, gravity, damping, dt)

    body.velocity_func = velocity
    return space


@pytest.fixture(autouse=True)
def sigint_as_in_a_terminal():
    """Python's own SIGINT handler, as in a terminal: a shell's background job (CI run under nohup, say)
    starts with SIGINT ignored, which `interrupts()` leaves alone (tested below)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_inside_a_pymunk_callback_is_kept_for_the_next_check(sig: int, capfd) -> None:
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with interrupts() as interrupted:
        _space_whose_step_signals(sig).step(0.1)  # returns: the callback did not raise into cffi
        assert interrupted.received
        with pytest.raises(KeyboardInterrupt):
            interrupted.check()
    assert "Traceback" not in capfd.readouterr().err
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_signal_elsewhere_raises_at_once() -> None:
    with interrupts() as interrupted, pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1_000_000):  # the handler runs at the next bytecode boundary
            pass
    assert interrupted.received


def test_without_a_signal_check_does_nothing() -> None:
    with interrupts() as interrupted:
        interrupted.check()
    assert not interrupted.received


def test_a_sigint_the_process_ignores_stays_ignored() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with interrupts() as interrupted:
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGINT)
        interrupted.check()
    assert not interrupted.received
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
