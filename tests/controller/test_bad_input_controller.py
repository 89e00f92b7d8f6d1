"""Bad input on every key the controller subscribes to, in process: the node's real
handlers on an isolated bus.  Whatever arrives, each sample is received or rejected (and counted in
health), the loop goes on with the next good state, and what reaches the motors stays within the
torque limits with the weights on the simplex."""

from __future__ import annotations

import numpy as np
import pytest
from bad_input import Capture, counts, inject_accounted, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import agent_pb2, job_pb2, state_pb2
from services.common.clock import STALE_RESYNC
from services.common.config import load_config
from services.common.keys import AXES
from services.controller.node import ControllerNode


class Loop:
    """The controller with a still robot at q_ready: ``step()`` feeds state/ft + state/joints."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.bus = isolated_bus(cfg, "controller")
        self.node = ControllerNode(cfg, self.bus, "lockstep")
        self.torques, self.status, self.obs = Capture(), Capture(), Capture()
        self.node.pub_torque, self.node.pub_status, self.node.pub_obs = self.torques, self.status, self.obs
        self.k = 0
        self.tau_max = np.asarray(cfg.robot.tau_max)

    def ft(self, step):
        msg = state_pb2.FtWrench(wrench=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0], frame="ft_sensor")
        msg.stamp.step = step
        return msg

    def joints(self, step):
        msg = state_pb2.JointState(q=list(self.cfg.robot.q_ready), dq=[0.0] * 7, tau_ext=[0.0] * 7, episode=1)
        msg.stamp.step, msg.stamp.sim_time = step, step * self.cfg.clock.dt
        return msg

    def step(self):
        """One good step; returns the torque command answering it."""
        self.k += 1
        self.bus.inject(self.bus.keys.ft, self.ft(self.k).SerializeToString())
        self.bus.inject(self.bus.keys.joints, self.joints(self.k).SerializeToString())
        cmd, status = self.torques.last, self.status.last
        assert cmd is not None and cmd.stamp.step == self.k, "the controller stopped answering"
        tau = np.asarray(cmd.tau)
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= self.tau_max + 1e-9), tau
        if self.k % self.cfg.clock.agent_decimation == 0:  # the 100 Hz status of this step
            assert status is not None and status.stamp.step == self.k
            w = np.asarray(status.weights_local).reshape(6, 3)
            assert np.all(w >= -1e-12) and np.allclose(w.sum(axis=1), 1.0, atol=1e-9), w
            assert np.all(np.asarray(status.f_d) >= 0.0)
        return cmd

    def obs_step(self) -> int:
        """Steps on to the next observation step; returns it."""
        self.step()
        while self.k % self.cfg.clock.agent_decimation:
            self.step()
        return self.k

    def target(self):
        msg = job_pb2.JobTarget(phase="insert", job="peg-in-hole")
        msg.stamp.step = self.k
        msg.pose.position.extend((self.node.ctrl.model.p + [0.0, 0.0, -0.01]).tolist())
        msg.pose.quaternion.extend([1.0, 0.0, 0.0, 0.0])
        return msg

    def agent(self, axis):
        msg = agent_pb2.AgentOutput(axis=axis, w1=0.7, w2=0.1, w3=0.2, f_d=2.0, action=[0.0] * 4)
        msg.stamp.step = self.k
        return msg


@pytest.fixture(scope="module")
def loop():
    loop = Loop(load_config())
    loop.obs_step()
    yield loop
    loop.bus.close()


KEYS = {  # key name -> (message class, a valid message now)
    "ft": (state_pb2.FtWrench, lambda lp: lp.ft(lp.k + 1)),
    "joints": (state_pb2.JointState, lambda lp: lp.joints(lp.k + 1)),
    "job_target": (job_pb2.JobTarget, Loop.target),
    **{f"agent_out/{a}": (agent_pb2.AgentOutput, lambda lp, a=a: lp.agent(a)) for a in AXES},
}


@pytest.mark.parametrize("name", list(KEYS))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_bad_samples_are_counted_and_the_motors_stay_safe(loop, name, data):
    cls, valid = KEYS[name]
    loop.obs_step()  # answers must answer an observation that was sent
    key = loop.bus.keys.agent_out(name.split("/")[1]) if "/" in name else getattr(loop.bus.keys, name)
    inject_accounted(data, loop.bus, key, cls, valid(loop))
    loop.step()
    loop.step()


def test_answers_that_answer_nothing_are_refused(loop):
    k = loop.obs_step()
    good = loop.agent("z")
    key = loop.bus.keys.agent_out("z")
    for step, axis, w in ((k + 10, "z", (0.7, 0.1, 0.2)), (k - 1000, "z", (0.7, 0.1, 0.2)),
                          (k, "x", (0.7, 0.1, 0.2)), (k, "z", (0.7, 0.7, 0.2))):
        bad = agent_pb2.AgentOutput()
        bad.CopyFrom(good)
        bad.stamp.step, bad.axis = step, axis
        bad.w1, bad.w2, bad.w3 = w
        before = counts(loop.bus, key)
        loop.bus.inject(key, bad.SerializeToString())
        assert counts(loop.bus, key)[1] == before[1] + 1, (step, axis, w)
    far = loop.target()
    far.pose.position[0] += 1.0
    before = counts(loop.bus, loop.bus.keys.job_target)
    loop.bus.inject(loop.bus.keys.job_target, far.SerializeToString())
    assert counts(loop.bus, loop.bus.keys.job_target)[1] == before[1] + 1
    loop.step()


def test_a_refused_answer_counts_as_answered(loop):
    """Lockstep waits for the answers of the agents alive; a refused one (off the simplex) answers
    the observation all the same: no wait, and that axis's weights are not fresh (safe ones)."""
    node = loop.node
    with node.lock:
        node.alive.add("agent-z")
    try:
        loop.obs_step()  # this observation expects agent-z's answer
        bad = loop.agent("z")
        bad.w1, bad.w2, bad.w3 = 0.5, 0.5, 0.5
        loop.bus.inject(loop.bus.keys.agent_out("z"), bad.SerializeToString())
        for _ in range(loop.cfg.clock.agent_decimation):
            loop.step()  # would find no command if the controller waited for agent-z
        assert node.waiting_since is None and loop.status.last.safe_weights
    finally:
        with node.lock:
            node.alive.discard("agent-z")
        loop.obs_step()


def test_a_bogus_future_step_does_not_stall_the_loop(loop):
    """A far-future state (with its F/T reading) gets computed; the real, older steps are then
    rejected as stale until STALE_RESYNC of them in a row show the stream went back: resync."""
    far = loop.k + 10**9
    loop.bus.inject(loop.bus.keys.ft, loop.ft(far).SerializeToString())
    loop.bus.inject(loop.bus.keys.joints, loop.joints(far).SerializeToString())
    assert loop.torques.last.stamp.step == far
    resyncs = loop.bus.counters.get("resyncs")
    for _ in range(STALE_RESYNC - 1):
        loop.k += 1
        loop.bus.inject(loop.bus.keys.ft, loop.ft(loop.k).SerializeToString())
        loop.bus.inject(loop.bus.keys.joints, loop.joints(loop.k).SerializeToString())
        assert loop.torques.last.stamp.step == far  # stale: not computed
    loop.step()  # the third in a row: followed again
    assert loop.bus.counters.get("resyncs") == resyncs + 1
    for _ in range(20):
        loop.step()
