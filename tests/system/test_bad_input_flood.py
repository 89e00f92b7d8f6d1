"""A flood of bad samples over Zenoh against the running lockstep stack: on every key
the sim, the controller, the agents and the job subscribe to, ten times the key's nominal rate of
payloads that fail validation (garbage, truncated, wrong lengths, NaN, out of range) for two
seconds.  No service dies or stalls (the sim steps on, the job keeps planning), every bad sample
shows in the subscriber's health, and what the controller commands stays within the torque limits
with the weights on the simplex."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from bad_input import decodes
from stack_helpers import start_stack

from a3cqp.v1 import agent_pb2, control_pb2, health_pb2, job_pb2, state_pb2, train_pb2
from services.common.bus import Bus
from services.common.keys import AXES, KEY_TABLE

FLOOD_S = 2.0
SUBSCRIBERS = {  # key name -> the services that subscribe to it (each one's own: tests/*/test_bad_input*)
    "cmd_torque": ("sim",), "operator_wrench": ("sim",), "sim_control": ("sim",),
    "ft": ("controller",), "joints": ("controller",), "job_target": ("controller",),
    **{f"agent_out/{a}": ("controller",) for a in AXES},
    "agent_obs": tuple(f"agent-{a}" for a in AXES), "policy": tuple(f"agent-{a}" for a in AXES),
    "controller_status": ("job",), "job_control": ("job",),
}
NOMINAL_HZ = {"1 kHz": 1000.0, "100 Hz": 100.0}  # the others (on demand, per update, ...): 10 Hz


def bad_payloads(key_name: str) -> list[bytes]:
    """Payloads of the key's message type that validation refuses."""
    cls = KEY_TABLE[key_name.split("/")[0]].message
    nan = [math.nan] * 7
    candidates = [b"\xff\x00\x13garbage", b"\x0a\xff", state_pb2.JointState(q=nan).SerializeToString(),
                  state_pb2.JointState(q=[0.0] * 3, dq=[0.0] * 7, tau_ext=[0.0] * 7).SerializeToString(),
                  state_pb2.FtWrench(wrench=[1e9] * 6).SerializeToString(),
                  control_pb2.TorqueCommand(tau=[0.0] * 6).SerializeToString(),
                  control_pb2.TorqueCommand(tau=[math.inf] * 7).SerializeToString(),
                  agent_pb2.AgentOutput(axis="z", w1=7.0, action=[0.0] * 4).SerializeToString(),
                  agent_pb2.AgentObservation(e_x=[0.0] * 5).SerializeToString(),
                  job_pb2.JobControl(approach_error=[0.0] * 3).SerializeToString(),
                  train_pb2.PolicyParameters(tensors=[train_pb2.Tensor(data=[math.nan])]).SerializeToString()]
    bad = [p for p in candidates if not decodes(cls, p)]
    assert bad, key_name
    return bad


class Healths:
    def __init__(self, bus: Bus):
        self.latest: dict[str, health_pb2.Health] = {}
        self.cond = threading.Condition()
        bus.subscribe(bus.keys.health("*"), health_pb2.Health, self._on)

    def _on(self, msg, _key):
        with self.cond:
            self.latest[msg.service] = msg
            self.cond.notify_all()

    def rejected(self, service: str, key: str) -> int:
        msg = self.latest.get(service)
        return msg.counters.get(f"rejected/{key}", 0) if msg else 0


def test_a_flood_of_bad_samples_is_counted_and_stops_nothing(stack_cfg, router, services):
    tau_max = np.asarray(stack_cfg.robot.tau_max)
    seen = {"step": 0, "target": 0, "bad": []}

    def on_status(msg, _k):
        seen["step"] = max(seen["step"], msg.stamp.step)
        tau, w = np.asarray(msg.tau), np.asarray(msg.weights_local).reshape(6, 3)
        if not (np.all(np.abs(tau) <= tau_max + 1e-9) and np.all(w >= -1e-12)
                and np.allclose(w.sum(axis=1), 1.0, atol=1e-9)):
            seen["bad"].append(msg)

    with Bus("test-probe", stack_cfg, health=False) as bus:
        healths = Healths(bus)
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, on_status)
        bus.subscribe(bus.keys.job_target, job_pb2.JobTarget,
                      lambda m, _k: seen.__setitem__("target", max(seen["target"], m.stamp.step)))
        procs = start_stack(services, router, ["peg-in-hole", "--cycles", "0"], "peg_in_hole")
        names = {"sim", "controller", "job", *(f"agent-{a}" for a in AXES)}
        with healths.cond:
            assert healths.cond.wait_for(lambda: names <= set(healths.latest) and seen["step"] > 500, 120)
        keys = {name: bus.keys.agent_out(name.split("/")[1]) if "/" in name else getattr(bus.keys, name)
                for name in SUBSCRIBERS}
        pubs = {name: bus.publisher(key) for name, key in keys.items()}
        for name, pub in pubs.items():  # the routes to the subscribers exist: nothing is lost
            matched = threading.Event()
            listener = pub._pub.declare_matching_listener(lambda s, m=matched: s.matching and m.set())
            if pub._pub.matching_status.matching:
                matched.set()
            assert matched.wait(10), name
            listener.undeclare()
        with healths.cond:
            before = {(s, k): healths.rejected(s, keys[k]) for k, subs in SUBSCRIBERS.items() for s in subs}
        payloads = {name: bad_payloads(name) for name in SUBSCRIBERS}
        rates = {name: 10 * NOMINAL_HZ.get(KEY_TABLE[name.split("/")[0]].rate, 10.0) for name in SUBSCRIBERS}
        sent = dict.fromkeys(SUBSCRIBERS, 0)
        step0, target0, t0 = seen["step"], seen["target"], time.monotonic()
        while (elapsed := time.monotonic() - t0) < FLOOD_S:
            for name, pub in pubs.items():
                due = int(elapsed * rates[name]) + 1
                while sent[name] < due:
                    pub.put_bytes(payloads[name][sent[name] % len(payloads[name])])
                    sent[name] += 1
            threading.Event().wait(0.002)
        print(f"flood: {sum(sent.values())} bad samples in {time.monotonic() - t0:.1f} s; the sim went "
              f"from step {step0} to {seen['step']} meanwhile")
        assert seen["step"] > step0, "the loop stalled under the flood"

        def counted():
            return all(healths.rejected(s, keys[k]) - before[s, k] >= sent[k]
                       for k, subs in SUBSCRIBERS.items() for s in subs)

        with healths.cond:
            ok = healths.cond.wait_for(counted, 60)  # awaited: a loaded machine drains slowly
            missing = {(s, k): (healths.rejected(s, keys[k]) - before[s, k], sent[k])
                       for k, subs in SUBSCRIBERS.items() for s in subs
                       if healths.rejected(s, keys[k]) - before[s, k] < sent[k]}
        assert ok, f"bad samples not counted in health (counted, sent): {missing}"
        step1 = seen["step"]
        with healths.cond:
            went_on = healths.cond.wait_for(
                lambda: seen["step"] > step1 + 200 and seen["target"] > target0, 60)
        assert went_on, "the stack did not go on after the flood"
    assert not seen["bad"], seen["bad"][:1]
    for proc in procs:
        assert proc.proc.poll() is None, f"{proc.args} died:\n{proc.output[-2000:]}"
