"""How a service process lives and stops.

A service started by a supervisor (``a3cqp up``, an evaluation lane) dies with it: the supervisor
names itself in the child's environment (:func:`child_environment`), and the child asks the kernel
for a SIGTERM when that parent goes (:func:`die_with_spawner`, ``PR_SET_PDEATHSIG``): a launcher
killed by SIGKILL, an OOM kill or a closed terminal leaves no service behind. Linux ties the signal to
the *thread* that started the child: a supervisor starts its services from a thread that lives as long
as they should.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
import threading
import time

PARENT_ENV = "A3CQP_PARENT_PID"  # the pid of the supervisor that started this process
PR_SET_PDEATHSIG = 1
SIGNAL_POLL_S = 0.1  # how soon a main thread waiting on a StopEvent runs a signal's handler
log = logging.getLogger(__name__)


def _libc_prctl():
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _libc_prctl()  # resolved here: a forked child (a ``preexec_fn``) must not dlopen


def on_first_signal(callback, signals=(signal.SIGINT, signal.SIGTERM)) -> None:
    """``callback()`` on the first of ``signals``; the later ones are ignored. Python runs a handler
    between two bytecodes of the main thread, so a second signal can run it again inside the first
    one; ``Event.set`` there took the event's lock twice and the service hung for good (an operator,
    its launcher killed: six nested handlers, measured with py-spy)."""
    fired: list[int] = []

    def handler(signum, _frame) -> None:
        if fired:
            return
        fired.append(signum)
        callback()

    for sig in signals:
        signal.signal(sig, handler)


class StopEvent(threading.Event):
    """A :class:`threading.Event` whose :meth:`wait` returns to Python every ``SIGNAL_POLL_S``.

    The kernel delivers a process's SIGTERM to any of its threads; when one of Zenoh's got it, Python
    only noted it, and a main thread blocked in a plain ``Event.wait()`` never ran the handler: 1 to 4
    of 12 services of a killed launcher lived on for good, one run in two (and ``a3cqp down`` needed
    its SIGKILL). Waiting in slices, the main thread runs the handler within a slice."""

    def wait(self, timeout: float | None = None) -> bool:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = SIGNAL_POLL_S if deadline is None else min(SIGNAL_POLL_S, deadline - time.monotonic())
            if super().wait(max(left, 0.0)) or (deadline is not None and time.monotonic() >= deadline):
                return self.is_set()


def stop_on_signals() -> StopEvent:
    """An event that SIGINT or SIGTERM sets: a service runs until it is set, then closes cleanly
    (its main thread waits on it: :class:`StopEvent`)."""
    stop = StopEvent()
    on_first_signal(stop.set)
    return stop


def signal_on_parent_death(sig: int = signal.SIGTERM) -> bool:
    """``sig`` to this process when its parent (the thread that forked it) dies; False where the
    platform has no such thing (not Linux). Safe in a ``preexec_fn``."""
    return _PRCTL is not None and _PRCTL(PR_SET_PDEATHSIG, int(sig)) == 0


def child_environment(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a child that must die with this process (see :func:`die_with_spawner`)."""
    return {**env, PARENT_ENV: str(os.getpid())}


def die_with_spawner() -> None:
    """When a supervisor started this process (:data:`PARENT_ENV`): a SIGTERM when it dies, and an
    exit now if it is gone already (it died between the fork and here). The variable is consumed, so
    what this process starts in turn is not tied to its supervisor."""
    spawner = os.environ.pop(PARENT_ENV, None)
    if not spawner:
        return
    if not signal_on_parent_death(signal.SIGTERM):
        return
    if str(os.getppid()) != spawner:
        log.error("the supervisor that started this process (pid %s) is gone: exiting", spawner)
        raise SystemExit(1)
