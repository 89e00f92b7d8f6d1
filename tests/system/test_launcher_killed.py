"""``a3cqp up`` killed by SIGKILL (what an OOM kill or a crashed terminal does): every service it
started stops within 2 s, and a new ``a3cqp up`` on the same router endpoint and run directory comes
up healthy. While a stack runs, a second ``a3cqp up`` says so at once instead of starting."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time

import pytest
from fault_harness import LauncherStack
from stack_helpers import REPO

pytestmark = pytest.mark.system

ORPHAN_LIMIT_S = 2.0


def still_running(pids, timeout: float, ended: dict | None = None) -> list[int]:
    """The processes of ``pids`` that have not ended within ``timeout`` (awaited on pidfds);
    ``ended`` gets each one's time to end [s]."""
    ended = {} if ended is None else ended
    t0 = time.monotonic()
    fds = {}
    for pid in pids:
        try:
            fds[os.pidfd_open(pid)] = pid
        except ProcessLookupError:
            pass
    try:
        deadline = time.monotonic() + timeout
        while fds and (remaining := deadline - time.monotonic()) > 0:
            ready, _, _ = select.select(list(fds), [], [], remaining)
            for fd in ready:
                os.close(fd)
                ended[fds.pop(fd)] = round(time.monotonic() - t0, 3)
        return sorted(fds.values())
    finally:
        for fd in fds:
            os.close(fd)


def test_a_killed_launcher_leaves_no_service_and_a_new_one_comes_up(tmp_path):
    with LauncherStack(tmp_path, "peg-in-hole") as stack:
        stack.start()
        services = stack.pids()
        assert len(services) >= 10, services

        second = subprocess.run([sys.executable, "-m", "services.cli", *stack.up_args()], cwd=REPO,
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 1 and "a stack is already running" in second.stderr, second.stderr
        assert "a3cqp down --run-dir" in second.stderr
        assert stack.pids() == services, "the refused `a3cqp up` touched the running stack"

        assert stack.wait_standbys()
        standbys = stack.pids("standby_pid")
        assert set(standbys) == set(services)

        os.kill(stack.up.proc.pid, signal.SIGKILL)
        ended: dict[int, float] = {}
        left = still_running([*services.values(), *standbys.values()], ORPHAN_LIMIT_S, ended)
        names = {pid: name for name, pid in services.items()}
        names.update({pid: f"{name} (standby)" for name, pid in standbys.items()})
        print("ended after the launcher's SIGKILL [s]:", {names[p]: t for p, t in sorted(ended.items())})
        assert not left, f"alive {ORPHAN_LIMIT_S} s after the launcher's SIGKILL: {[names[p] for p in left]}"
        stack.up.proc.wait(10)
        stack.watch.close()

        stack.start()  # the same endpoint and run directory: no port in use, no stale token
        assert "Address already in use" not in stack.up.output
        assert set(stack.pids()) == set(services)
        assert not set(stack.pids().values()) & set(services.values())
