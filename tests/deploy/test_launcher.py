"""`a3cqp up` / `ps` / `down` on real services: router, sim and controller over Zenoh."""

import json
import os
import signal
import subprocess
import sys

import pytest
from stack_helpers import REPO, ServiceProcess

from services.common.net import loopback_endpoint

pytestmark = pytest.mark.system  # `a3cqp up` starts a router, the sim and the controller


def pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_up_restarts_a_killed_service_and_down_leaves_nothing(tmp_path):
    endpoint = loopback_endpoint()
    run_dir = tmp_path / "stack"
    up = ServiceProcess(["up", "router", "sim", "controller", "--router", endpoint,
                         "--run-dir", str(run_dir)], endpoint)
    try:
        up.wait_for_line("services healthy", timeout=120)
        state = json.loads((run_dir / "state.json").read_text())
        pids = {name: s["pid"] for name, s in state["services"].items()}
        assert set(pids) == {"router", "sim", "controller"}
        assert all(pid_alive(pid) for pid in pids.values())
        ps = subprocess.run([sys.executable, "-m", "services.cli", "ps", "--run-dir", str(run_dir)],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
        assert ps.returncode == 0 and "controller" in ps.stdout and "healthy" in ps.stdout

        # one warm standby per service, prepared one after the other
        up.wait_for_line("standby ready", timeout=120, count=3)
        state = json.loads((run_dir / "state.json").read_text())
        standby = state["services"]["controller"]["standby_pid"]
        assert standby and pid_alive(standby) and standby not in pids.values()

        os.kill(pids["controller"], signal.SIGKILL)
        up.wait_for_line("exited with code -9; restarting", timeout=30)
        assert up.wait_for_line("from its standby", timeout=30).split("started (pid ")[1].startswith(
            f"{standby})")   # the standby took over
        up.wait_for_line("healthy again (restart 1)", timeout=60)
        up.wait_for_line("standby ready", timeout=120, count=4)   # and a new one follows
        state = json.loads((run_dir / "state.json").read_text())
        assert state["services"]["controller"]["restarts"] == 1
        assert state["services"]["controller"]["pid"] == standby
        assert state["services"]["controller"]["standby_pid"] not in (None, standby)
        new_pids = [s[k] for s in state["services"].values() for k in ("pid", "standby_pid")]
        assert (run_dir / "logs" / "controller.log").exists()

        down = subprocess.run([sys.executable, "-m", "services.cli", "down", "--run-dir", str(run_dir)],
                              cwd=REPO, capture_output=True, text=True, timeout=60)
        assert down.returncode == 0, down.stdout + down.stderr
        assert up.proc.wait(30) == 0
        assert not any(pid_alive(pid) for pid in new_pids), "a service or a standby outlived `a3cqp down`"
    finally:
        up.stop()
