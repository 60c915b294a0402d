"""SIGINT, SIGTERM and SIGHUP all stop ``amot`` the way Ctrl-C does.

Python turns SIGINT into :class:`KeyboardInterrupt`, but SIGTERM (what ``kill PID``, schedulers
and container runtimes send) and SIGHUP (a closed terminal) kill the interpreter outright: no
``finally`` runs, hidden ``.partial`` files stay behind, no ``summary.json`` is written and the
exit status is the shell's 128 + signal. :func:`stop_on_signals` installs one handler for the
three signals that raises :class:`Stopped` (a ``KeyboardInterrupt``), so every clean-up path
written for Ctrl-C runs for all of them. The exit status is then ``128 + signal number``
(130 SIGINT, 143 SIGTERM, 129 SIGHUP), the convention shells and schedulers read.

The first signal raises; further ones during the clean stop are recorded and ignored, so a
second Ctrl-C cannot cut a clean-up in half (SIGKILL still ends the process at once).

Inside :func:`polled` (the per-frame loop of ``track_sequence``) the handler only records the
signal, and the loop raises it from :func:`raise_if_stopped` between frames, waiting on its
queues with short timeouts. An exception raised by a signal handler lands at whatever bytecode
the main thread is running, and in a few spots it leaks a lock: in ``Condition.__enter__``
after the lock is taken, or at the start of ``Condition.__exit__`` before it is released
(CPython bpo-29988; the harness below finds both).
A frame loop that hands items through ``queue.Queue`` is in such spots often; a queue whose lock
leaked blocks the next ``put`` for ever, so the clean stop itself would hang. Measured with
``tests/signal_harness.py --raw 20000`` (SIGHUP every ~1 ms against the pipeline's queue
hand-offs): 35 of 18,362 stops (0.2 %) left a queue lock held, 2 more raised "release unlocked
lock"; inside ``polled``: none of 1,500 (``tests/test_signals.py``).
"""
from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

SIGNALS: tuple[signal.Signals, ...] = tuple(
    s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)

#: seconds between two checks for a recorded stop signal where code waits inside :func:`polled`
POLL_S = 0.1

_received: list[int] = []
_active: list[bool] = []  # non-empty inside stop_on_signals()
_polled: list[bool] = []  # non-empty inside polled(): the handler records, the code raises


class Stopped(KeyboardInterrupt):
    """Raised in the main thread by the first SIGINT / SIGTERM / SIGHUP; ``signum`` tells which."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def received() -> int | None:
    """The number of the first stop signal received since :func:`stop_on_signals` began, or None."""
    return _received[0] if _received else None


def raise_if_stopped() -> None:
    """Raise :class:`Stopped` if a stop signal has been received: called once per frame, so a
    stop still happens when library code swallowed the exception raised by the handler."""
    if _received:
        raise Stopped(_received[0])


def exit_code(default_signum: int = signal.SIGINT) -> int:
    """``128 + signal``: of the signal received, else of ``default_signum`` (a plain
    KeyboardInterrupt counts as SIGINT)."""
    return 128 + int(received() or default_signum)


def signal_name(default_signum: int = signal.SIGINT) -> str:
    return signal.Signals(received() or default_signum).name


def _handler(signum: int, frame: FrameType | None) -> None:
    _received.append(signum)
    if len(_received) == 1 and not _polled:
        raise Stopped(signum)


@contextmanager
def polled() -> Iterator[None]:
    """Within the block a stop signal is only recorded: the block must call
    :func:`raise_if_stopped` often (every blocking wait in it has a short timeout). A signal
    recorded before the block, or left unraised at its normal end, raises on entry / exit.
    Outside the main thread (where no handler runs) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raise_if_stopped()
    _polled.append(True)
    try:
        yield
    finally:
        _polled.pop()
    raise_if_stopped()


@contextmanager
def stop_on_signals() -> Iterator[None]:
    """Within the block, SIGINT/SIGTERM/SIGHUP raise :class:`Stopped` once; previous handlers
    are restored afterwards. Outside the main thread (where handlers cannot be set) it does
    nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    _received.clear()
    _active.append(True)
    reinstall()
    try:
        yield
    finally:
        _active.pop()
        for s, h in previous.items():
            signal.signal(s, h)


def reinstall() -> None:
    """Put the handlers back inside :func:`stop_on_signals` (after a library such as Ray's
    core worker installed its own for SIGTERM)."""
    if _active and threading.current_thread() is threading.main_thread():
        for s in SIGNALS:
            signal.signal(s, _handler)


def worker_init() -> None:
    """Initializer of a process-pool worker: ignore stop signals while idle (the pool shuts it
    down); a task wraps its work in :func:`stop_on_signals` to stop on the parent's SIGTERM."""
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)
