"""``a3cqp up --robot franka-sim``: franka-sim and the whole stack on it (controller, six agents, the
peg-in-hole job, the dashboard), each healthy, the arm driven by the job; Ctrl-C stops it all.

It starts its own franka-sim on port 1337: the other modules' servers are gone by then (one per
module)."""

from __future__ import annotations

import signal

import numpy as np
import pytest
from fr3_helpers import Follow
from stack_helpers import ServiceProcess

from services.common.bus import Bus
from services.common.config import load_config
from services.common.net import free_tcp_port, loopback_endpoint

pytestmark = pytest.mark.system  # a3cqp up: a router, franka-sim, the stack


def test_up_runs_the_whole_stack_on_franka_sim(tmp_path):
    endpoint = loopback_endpoint()
    up = ServiceProcess(["up", "--robot", "franka-sim", "--router", endpoint, "--run-dir", str(tmp_path),
                         "--set", f"DASHBOARD_PORT={free_tcp_port()}", "--quiet"], endpoint)
    try:
        up.wait_for_line("services healthy", timeout=240)
        with Bus("fr3-up-test", load_config(overrides={"bus": {"connect": [endpoint]}}), health=False) as bus:
            follow = Follow(bus)
            follow.wait_statuses(300, timeout=30)  # the last services settle (the dashboard loads)
            window = follow.wait_statuses(300, timeout=30)
            follow.wait(lambda: bool(follow.robot), 5, "robot/status")
        assert follow.robot[-1].state == "running" and not follow.faults
        fresh = 1.0 - np.mean([s.safe_weights for s in window])
        assert fresh > 0.9, fresh  # the six agents answer (their weights are the controller's)
        tcp = np.array([follow.tcp(s) for s in window if len(s.target.position) == 3])
        assert len(tcp) > 200 and np.linalg.norm(tcp - tcp[0], axis=1).max() > 0.01  # the job moves it
    finally:
        if up.proc.poll() is None:
            up.proc.send_signal(signal.SIGINT)
        assert up.proc.wait(60) == 0, up.output
        up.stop()
