"""The job on a real arm's faults (``robot/fault``): paused, it sends no new motion (the target holds
the tool where it is) and says why on ``job/event``; once the fault is cleared it starts its cycle
afresh from the tool's current pose (the controller, recovered, holds that pose until a target from
there arrives: no jump).

In process: the node's real handlers on an isolated bus (samples injected through the bus's own
validation), the tool following each target as a stiff controller would; and once over Zenoh
through a real router."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from bad_input import Capture, isolated_bus

from a3cqp.v1 import control_pb2, job_pb2, robot_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.job.node import JOBS, JobNode

HOME = np.array([0.307, 0.0, 0.457])
DOWN = [1.0, 0.0, 0.0, 0.0]  # xyzw: the tool pointing down


def status(cfg, step: int, tcp, quat=DOWN) -> control_pb2.ControllerStatus:
    msg = control_pb2.ControllerStatus(f_ope_local=[0.0] * 6, f_env_local=[0.0] * 6, episode=1)
    msg.stamp.step, msg.stamp.sim_time = step, step * cfg.clock.dt
    msg.pose.position.extend(np.asarray(tcp, dtype=float).tolist())
    msg.pose.quaternion.extend(quat)
    return msg


def fault(step: int, cleared: bool = False, kind: str = "reflex",
          detail: str = "cartesian_reflex: the tool hit something") -> robot_pb2.RobotFault:
    msg = robot_pb2.RobotFault(kind="" if cleared else kind, detail="recovered" if cleared else detail,
                               errors=[] if cleared else ["cartesian_reflex_flag"], cleared=cleared,
                               step=step)
    msg.stamp.step, msg.stamp.sim_time = step, step * 1e-3
    return msg


class Arm:
    """The job node on an isolated bus and an arm that follows its targets."""

    def __init__(self, name: str, cfg=None):
        self.cfg = cfg or load_config()
        self.bus = isolated_bus(self.cfg, "job")
        self.node = JobNode(self.cfg, self.bus, name)
        self.targets, self.events = Capture(), Capture()
        self.node.pub_target, self.node.pub_event = self.targets, self.events
        self.k = 0
        self.tcp = HOME.copy()
        self.quat = list(DOWN)

    def tick(self, follow: bool = True) -> job_pb2.JobTarget:
        self.k += self.cfg.clock.agent_decimation
        n = len(self.targets.items)
        assert self.bus.inject(self.bus.keys.controller_status,
                               status(self.cfg, self.k, self.tcp, self.quat).SerializeToString()) == 1
        assert len(self.targets.items) == n + 1, "the job did not answer the status"
        target = self.targets.last
        assert target.stamp.step == self.k
        if follow:
            self.tcp = np.array(target.pose.position)
        return target

    def fault(self, cleared: bool = False, **kw) -> None:
        payload = fault(self.k, cleared, **kw).SerializeToString()
        assert self.bus.inject(self.bus.keys.robot_fault, payload) == 1

    def close(self) -> None:
        self.bus.close()


@pytest.fixture(params=JOBS)
def arm(request):
    arm = Arm(request.param)
    yield arm
    arm.close()


def test_a_fault_pauses_the_job_at_the_tool_and_a_cleared_one_restarts_it_from_there(arm):
    moving = [arm.tick() for _ in range(60)]
    assert np.linalg.norm(arm.tcp - HOME) > 0.01, "the job never moved the tool"
    assert all(t.phase not in ("paused", "stopped") for t in moving)
    trial = arm.node.trial

    arm.fault()
    paused = arm.events.last
    assert paused.kind == job_pb2.JobEvent.INFO and paused.phase == "paused"
    assert "reflex" in paused.reason and "the tool hit something" in paused.reason, paused.reason
    assert "cartesian_reflex_flag" in paused.reason
    # Paused: every target is the tool where it is, the reflex having stopped it off the plan (and
    # wherever it is moved to while the fault lasts).
    stopped_at = arm.tcp + np.array([0.004, -0.003, 0.002])
    for offset in (0.0, 0.001, 0.002):
        arm.tcp = stopped_at + offset
        arm.quat = [0.9998477, 0.0, 0.0174524, 0.0]  # tilted 2 deg by the reflex
        target = arm.tick(follow=False)
        assert target.phase == "paused"
        assert np.allclose(target.pose.position, arm.tcp, atol=1e-12)
        assert np.allclose(target.pose.quaternion, arm.quat, atol=1e-12)
    assert arm.node.trial == trial

    arm.fault(cleared=True)
    resumed = arm.events.last
    assert resumed.kind == job_pb2.JobEvent.INFO and resumed.phase == "resumed"
    assert "current pose" in resumed.reason
    restarted_at = arm.tcp.copy()
    first = arm.tick()
    assert first.phase not in ("paused", "stopped")
    assert np.allclose(first.pose.position, restarted_at, atol=1e-9), "the fresh cycle jumped"
    assert arm.node.trial == trial + 1
    phase_events = [e for e in arm.events.items[arm.events.items.index(resumed):]
                    if e.kind == job_pb2.JobEvent.PHASE]
    assert phase_events and phase_events[0].phase == first.phase  # the cycle's first phase, afresh
    steps = [first] + [arm.tick() for _ in range(100)]
    positions = np.array([t.pose.position for t in steps])
    assert np.linalg.norm(positions[-1] - restarted_at) > 0.005, "the job did not move on"
    # no jump: the plan starts from rest at the tool, and no agent period moves the target further
    # than a minimum-jerk move's peak speed (1.875x its mean, the job's speed) allows
    per_period = arm.cfg.job.speed * arm.cfg.clock.agent_decimation * arm.cfg.clock.dt
    moves = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert moves[0] < 0.1 * per_period and np.max(moves) <= 1.875 * per_period + 1e-9, moves[:5]


def test_peg_in_hole_restarted_after_a_fault_goes_home_first():
    arm = Arm("peg-in-hole")
    try:
        for _ in range(5):
            arm.tick()
        while arm.targets.last.phase != "approach":
            arm.tick()
        for _ in range(30):
            arm.tick()
        arm.fault()
        arm.tick(follow=False)
        arm.fault(cleared=True)
        target = arm.tick()
        assert target.phase == "home"  # the cycle starts over: from the tool to the job's home
        for _ in range(400):
            if arm.tick().phase != "home":
                break
        assert np.linalg.norm(arm.tcp - HOME) < arm.cfg.job.arrive_tolerance + 1e-3
    finally:
        arm.close()


def test_a_stopped_job_stays_stopped_when_the_fault_clears(arm):
    for _ in range(10):
        arm.tick()
    arm.bus.inject(arm.bus.keys.job_control,
                   job_pb2.JobControl(command=job_pb2.JobControl.STOP).SerializeToString())
    arm.fault()
    assert arm.tick(follow=False).phase == "stopped"  # stopped it was, and stays
    arm.fault(cleared=True)
    target = arm.tick(follow=False)
    assert target.phase == "stopped" and np.allclose(target.pose.position, arm.tcp)
    arm.bus.inject(arm.bus.keys.job_control,
                   job_pb2.JobControl(command=job_pb2.JobControl.START).SerializeToString())
    assert arm.tick().phase not in ("paused", "stopped")


def test_a_second_fault_while_paused_is_reported_too(arm):
    arm.tick()
    arm.fault(kind="communication", detail="communication_constraints_violation")
    arm.fault(kind="connection", detail="connection lost")
    paused = [e for e in arm.events.items if e.phase == "paused"]
    assert [("communication" in e.reason, "connection" in e.reason) for e in paused] == [
        (True, False), (False, True)]
    assert arm.tick(follow=False).phase == "paused"


def test_over_zenoh_the_fault_pauses_the_job_and_the_recovery_restarts_it(stack_cfg):
    cfg = stack_cfg
    targets: list = []
    events: list = []
    arrived = threading.Condition()

    def keep(into):
        def on(msg, _key):
            with arrived:
                into.append(msg)
                arrived.notify_all()
        return on

    def wait_for(what, timeout=10.0):
        with arrived:
            assert arrived.wait_for(what, timeout), (targets[-3:], events[-3:])

    with Bus("job", cfg, health=False) as job_bus, Bus("probe-robot", cfg, health=False) as probe:
        JobNode(cfg, job_bus, "peg-in-hole")
        probe.subscribe(probe.keys.job_target, job_pb2.JobTarget, keep(targets))
        probe.subscribe(probe.keys.job_event, job_pb2.JobEvent, keep(events))
        pub_status = probe.publisher(probe.keys.controller_status)
        pub_fault = probe.publisher(probe.keys.robot_fault)
        assert pub_status.wait_matched(10) and pub_fault.wait_matched(10)
        tcp, k = HOME.copy(), 0

        def step(follow=True):
            nonlocal tcp, k
            k += cfg.clock.agent_decimation
            pub_status.put(status(cfg, k, tcp))
            wait_for(lambda: targets and targets[-1].stamp.step == k)
            if follow:
                tcp = np.array(targets[-1].pose.position)
            return targets[-1]

        for _ in range(40):
            step()
        pub_fault.put(fault(k))
        wait_for(lambda: any(e.phase == "paused" for e in events))
        tcp = tcp + 0.003
        held = step(follow=False)
        assert held.phase == "paused" and np.allclose(held.pose.position, tcp)
        pub_fault.put(fault(k, cleared=True))
        wait_for(lambda: any(e.phase == "resumed" for e in events))
        first = step()
        assert first.phase == "home" and np.allclose(first.pose.position, held.pose.position, atol=1e-9)
