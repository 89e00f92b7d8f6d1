"""Faults on franka-sim: a stalled loop (the FCI's communication constraints) and a bad command
(the command contract) each stop the motion cleanly and publish the fault; ``a3cqp recover``
restarts it holding the current pose, without a jump."""

from __future__ import annotations

import os
import re
import signal
import threading
import time

import numpy as np
import pylibfranka
import pytest
from fr3_helpers import start_controller

from services.common.config import load_config
from services.common.robots.fr3_description import franka_config
from services.controller.franka.loop import FrankaLoop
from services.controller.franka.shared import SharedChannel

ABORT_LINE = "consecutive lost command cycles -- aborting the motion"  # franka-sim: the FCI gives up


def test_a_stalled_loop_faults_and_recovers_holding_the_pose(franka_sim, fr3_router, services, follow):
    controller = start_controller(services, fr3_router)
    loop_pid = int(re.search(r"the loop in process (\d+)", controller.output).group(1))
    follow.wait(lambda: any(s.state == "running" and s.cycles > 1000 for s in follow.robot), 60,
                "a running loop")
    before = follow.tcp(follow.wait_statuses(1, timeout=10)[0])
    aborts = sum(ABORT_LINE in line for line in franka_sim.lines)
    os.kill(loop_pid, signal.SIGSTOP)  # the fault itself: the loop's process does not run ...
    try:   # ... until the FCI has lost 20 cycles (20 ms) and aborted the motion
        franka_sim.wait_for_line(ABORT_LINE, timeout=10, count=aborts + 1)
    finally:
        os.kill(loop_pid, signal.SIGCONT)
    follow.wait(lambda: any(not f.cleared for f in follow.faults), 10, "robot/fault")
    fault = next(f for f in follow.faults if not f.cleared)
    assert fault.kind == "communication", fault
    assert "communication_constraints_violation" in fault.detail
    follow.wait(lambda: follow.robot[-1].state == "fault", 5, "the fault state")

    recover = services.start(["recover", "--timeout", "20"], fr3_router)
    assert recover.proc.wait(30) == 0, recover.output
    follow.wait(lambda: any(f.cleared for f in follow.faults), 10, "the cleared fault")
    follow.wait(lambda: follow.robot[-1].state == "running", 10, "the loop running again")
    after = follow.wait_statuses(100, timeout=20)  # the first second after the recovery
    tcp = np.array([follow.tcp(s) for s in after])
    assert np.linalg.norm(tcp - before, axis=1).max() < 2e-3  # no jump: within 2 mm of the pose held
    assert follow.robot[-1].recoveries == 1


class _NaNAfter:
    """The controller's step, whose torque turns NaN after ``n`` cycles (a bad value to stop on)."""

    def __init__(self, step, n: int):
        self.step, self.n, self.calls = step, n, 0

    def __call__(self, *args, **kwargs):
        result = self.step(*args, **kwargs)
        self.calls += 1
        if self.calls > self.n:
            result.tau[:] = np.nan
        return result


def test_a_non_finite_torque_stops_the_motion_cleanly(franka_sim):
    cfg = franka_config(load_config(overrides={"franka": {"loop_priority": 0}}))
    channel = SharedChannel.create(1024)
    events: list = []
    loop = FrankaLoop(cfg, channel, events.append)
    loop.ctrl.step = _NaNAfter(loop.ctrl.step, 500)  # after the warm-up's 200 and 300 in the motion
    sent: list = []
    thread = threading.Thread(target=loop.run)
    original_start = pylibfranka.Robot.start_torque_control
    try:
        def start_recorded(robot):
            return _Recording(original_start(robot), sent)

        pylibfranka.Robot.start_torque_control = start_recorded
        thread.start()
        deadline = time.monotonic() + 30
        while not events and time.monotonic() < deadline:  # the loop reports through ``events``
            thread.join(0.05)
    finally:
        pylibfranka.Robot.start_torque_control = original_start
        channel.raise_flag("stop")
        thread.join(10)
        channel.close()
    assert events and events[0][2] == "command", events
    assert "not finite" in events[0][3]
    torques = np.array(sent)
    assert np.isfinite(torques).all()  # no NaN ever reached the arm
    step = cfg.franka.tau_rate_share * cfg.franka.tau_rate_max * cfg.clock.dt
    assert (np.abs(np.diff(torques, axis=0)) <= step + 1e-9).all()  # within the torque-rate limit
    assert np.allclose(torques[-1], 0.0)  # the motion ended at zero command
    assert np.abs(np.array(loop.robot.read_once().dq)).max() < 0.05  # and the arm rests (its connection)


class _Recording:
    """libfranka's active control, every torque it is given kept (to check what reached the arm)."""

    def __init__(self, control, sent: list):
        self.control, self.sent = control, sent

    def readOnce(self):  # noqa: N802 - libfranka's name
        return self.control.readOnce()

    def writeOnce(self, command):  # noqa: N802
        self.sent.append(np.array(command.tau_J))
        return self.control.writeOnce(command)


pytestmark = pytest.mark.system  # franka-sim, the controller, a3cqp recover
