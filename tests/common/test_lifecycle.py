"""How a service process stops: its stop event sees a SIGTERM whichever thread the kernel gave it
to, a second signal inside the first handler does not hang it, and a child of a supervisor dies
with it (``PR_SET_PDEATHSIG``)."""

from __future__ import annotations

import os
import select
import socket
import subprocess
import sys
import textwrap

import pytest
from stack_helpers import REPO

from services.common.lifecycle import PARENT_ENV
from services.common.net import endpoint_in_use


def run_python(code: str, env: dict | None = None, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, **(env or {})})


def test_a_sigterm_that_lands_on_another_thread_stops_the_main_thread():
    """The kernel picks any thread for a process's signal; with a plain ``Event.wait()`` the main
    thread never ran the handler when a library thread got it (this script then hangs to its timeout)."""
    done = run_python("""
        import os, signal, threading, time
        from services.common.lifecycle import stop_on_signals
        stop = stop_on_signals()
        main = threading.get_native_id()
        def other():
            wchan = f"/proc/self/task/{main}/wchan"
            deadline = time.monotonic() + 10
            while "futex" not in open(wchan).read() and time.monotonic() < deadline:
                os.sched_yield()  # until the main thread blocks in stop.wait()
            signal.pthread_kill(threading.get_ident(), signal.SIGTERM)  # to this thread, not main
        threading.Thread(target=other, daemon=True).start()
        t0 = time.monotonic()
        stop.wait()
        print(f"stopped after {time.monotonic() - t0:.2f} s")
    """, timeout=20)
    assert done.returncode == 0 and "stopped after" in done.stdout, done.stderr
    assert float(done.stdout.split()[2]) < 2.0


def test_signals_in_a_burst_stop_once_and_do_not_hang():
    done = run_python("""
        import os, signal, time
        from services.common.lifecycle import stop_on_signals
        stop = stop_on_signals()
        for _ in range(20):
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)
        stop.wait()
        print("stopped", stop.is_set())
    """, timeout=20)
    assert done.returncode == 0 and "stopped True" in done.stdout, done.stderr


def test_a_child_started_with_the_parent_variable_dies_with_its_parent():
    """A parent that starts a service child (``PARENT_ENV``) and is then SIGKILLed: the child gets
    SIGTERM from the kernel and stops cleanly."""
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import os, signal, subprocess, sys
        from services.common.lifecycle import child_environment
        child = subprocess.Popen([sys.executable, "-c",
                                  "from services.common.lifecycle import die_with_spawner, stop_on_signals;"
                                  "die_with_spawner(); s = stop_on_signals(); print('up', flush=True);"
                                  "s.wait(); print('stopped cleanly', flush=True)"],
                                 env=child_environment(dict(os.environ)), stdout=sys.stdout)
        print(child.pid, flush=True)
        signal.pause()  # until the test kills this parent
    """)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        child_pid = int(parent.stdout.readline())
        assert parent.stdout.readline().strip() == "up"
        fd = os.pidfd_open(child_pid)
        parent.kill()
        parent.wait(10)
        ready, _, _ = select.select([fd], [], [], 5.0)
        os.close(fd)
        assert ready, "the child outlived its SIGKILLed parent"
        assert "stopped cleanly" in parent.stdout.read()
    finally:
        parent.kill()


def test_a_process_whose_supervisor_is_gone_exits_at_once():
    done = run_python("""
        from services.common.lifecycle import die_with_spawner
        die_with_spawner()
        print("still here")
    """, env={PARENT_ENV: "1"})  # not this process's parent
    assert done.returncode == 1 and "still here" not in done.stdout
    assert "is gone" in done.stderr


@pytest.mark.parametrize("taken", [True, False])
def test_endpoint_in_use(taken):
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        if taken:
            sock.listen()
            assert endpoint_in_use(f"tcp/127.0.0.1:{port}")
    if not taken:
        assert not endpoint_in_use(f"tcp/127.0.0.1:{port}")
    assert not endpoint_in_use(f"udp/127.0.0.1:{port}")
