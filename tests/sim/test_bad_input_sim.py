"""Bad input on every key the simulator subscribes to, in process: the node's real
handlers on an isolated bus, its real main loop one step at a time.  Every sample is received or
rejected (and counted in health), the sim steps on, the torque it applies stays within the limits
and the operator's wrench within ``sim.operator_max_force``."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from bad_input import Capture, counts, inject_accounted, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import control_pb2
from services.common.config import load_config
from services.sim.node import SimNode
from services.sim.world import SimWorld


class OneStep:
    """The sim node, lockstep, in the empty scene; ``step()`` runs its main loop for one step."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.world = SimWorld(cfg)
        self.world.reset("empty", 0)
        self.bus = isolated_bus(cfg, "sim")
        self.node = SimNode(cfg, self.bus, self.world, "empty", 0, "lockstep")
        self.joints = Capture()
        self.node.pub_joints, self.node.pub_ft, self.node.pub_scene = self.joints, Capture(), Capture()
        self.stop = threading.Event()

    def torque(self, tau=None):
        msg = control_pb2.TorqueCommand(tau=list(self.world.gravity_torque() if tau is None else tau))
        msg.stamp.step = self.node.step
        return msg

    def step(self) -> None:
        node = self.node
        node._handle_inbox()
        node.paused = False  # a PAUSE is no bad input: go on
        if node._tau_step != node.step:
            self.bus.inject(self.bus.keys.cmd_torque, self.torque().SerializeToString())
        before = node.step
        node.run(self.stop, max_steps=before + 1)
        assert node.step == before + 1, "the sim did not step"
        applied = np.asarray(self.joints.last.tau)
        assert np.all(np.isfinite(applied)) and np.all(np.abs(applied) <= self.world.tau_max + 1e-9)
        force = np.linalg.norm(self.world._op_wrench[:3])
        assert force <= self.cfg.sim.operator_max_force + 1e-9, force
        q, dq, _ = self.world.joint_state()
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(dq))


@pytest.fixture(scope="module")
def sim():
    sim = OneStep(load_config())
    sim.step()
    yield sim
    sim.bus.close()
    sim.world.close()


def wrench(_sim):
    msg = control_pb2.OperatorWrench(wrench=[0.0, 5.0, 0.0, 0.0, 0.0, 0.0], source="test", duration_s=0.04)
    msg.stamp.step = _sim.node.step
    return msg


def control(_sim):
    msg = control_pb2.SimControl(command=control_pb2.SimControl.RESUME)
    msg.stamp.step = _sim.node.step
    return msg


KEYS = {"cmd_torque": (control_pb2.TorqueCommand, OneStep.torque),
        "operator_wrench": (control_pb2.OperatorWrench, wrench),
        "sim_control": (control_pb2.SimControl, control)}


@pytest.mark.parametrize("name", list(KEYS))
@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_bad_samples_are_counted_and_the_sim_steps_on_within_limits(sim, name, data):
    cls, valid = KEYS[name]
    key = getattr(sim.bus.keys, name)
    inject_accounted(data, sim.bus, key, cls, valid(sim))
    sim.step()
    sim.step()


@pytest.mark.parametrize("msg", [
    control_pb2.OperatorWrench(wrench=[500.0, 0, 0, 0, 0, 0]),
    control_pb2.OperatorWrench(wrench=[0, 0, 0, 0, 0, 40.0]),
    control_pb2.SimControl(command=control_pb2.SimControl.RESET, scene="moon"),
    control_pb2.SimControl(command=control_pb2.SimControl.RESET, hole_offset=[0.2, 0, 0, 0, 0]),
    control_pb2.SimControl(command=control_pb2.SimControl.RESET, hole_offset=[0, 0, 0, 0.5, 0]),
    control_pb2.SimControl(command=7),
], ids=["push-500N", "twist-40Nm", "unknown-scene", "hole-20cm-off", "hole-tilted-29deg", "command-7"])
def test_values_beyond_the_configured_limits_are_refused(sim, msg):
    wrench_msg = isinstance(msg, control_pb2.OperatorWrench)
    key = sim.bus.keys.operator_wrench if wrench_msg else sim.bus.keys.sim_control
    episode = sim.node.episode
    before = counts(sim.bus, key)
    sim.bus.inject(key, msg.SerializeToString())
    assert counts(sim.bus, key) == (before[0], before[1] + 1)
    sim.step()
    assert sim.node.episode == episode


def test_a_huge_torque_is_clamped(sim):
    sim.bus.inject(sim.bus.keys.cmd_torque, sim.torque([5000.0, -5000.0] * 3 + [5000.0]).SerializeToString())
    sim.step()
    assert np.allclose(np.abs(sim.joints.last.tau), sim.world.tau_max)
