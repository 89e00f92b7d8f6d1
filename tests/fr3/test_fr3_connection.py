"""No arm to connect to: the controller says so on the bus (a ``connection`` fault) and waits; once
the arm answers (franka-sim started), ``a3cqp recover`` connects and the loop runs.

It starts its own franka-sim on port 1337, after the other modules' servers are gone."""

from __future__ import annotations

import pytest
from stack_helpers import ServiceProcess

pytestmark = pytest.mark.system  # the controller, franka-sim, a3cqp recover


def test_no_arm_is_a_connection_fault_then_recover_connects(fr3_router, services, follow):
    services.start(["controller", "--robot", "franka", "--robot-ip", "127.0.0.1"], fr3_router)
    follow.wait(lambda: any(f.kind == "connection" and not f.cleared for f in follow.faults), 60,
                "a connection fault")
    assert "refused" in next(f for f in follow.faults if f.kind == "connection").detail
    follow.wait(lambda: bool(follow.robot) and follow.robot[-1].state == "fault", 10, "the fault state")
    server = ServiceProcess(["franka-sim"], fr3_router)
    try:
        server.wait_for_line("listening on port 1337", timeout=120)
        recover = services.start(["recover", "--timeout", "30"], fr3_router)
        assert recover.proc.wait(60) == 0, recover.output
        follow.wait(lambda: follow.robot[-1].state == "running" and follow.robot[-1].cycles > 200, 30,
                    "the loop running")
    finally:
        for proc in reversed(services.started):  # the controller first: it holds the connection
            proc.stop()
        server.stop()
