"""A probe on the bus for fault injection: it watches the whole stack and keeps, per
*window* (one fault each), the worst joint position overshoot, joint speed, torque and tool-tip
speed, the smoothness of the weights while the safe weights ramp in, and the timeline of every
service (liveliness, outputs, job events) that the fault runner reads its figures from.

Only compact records are kept: the 1 kHz streams are folded into running worst values and
transitions (braking on/off, gaps in the step sequence); the 100 Hz outputs keep (wall, step).
"""

from __future__ import annotations

import threading
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from a3cqp.v1 import agent_pb2, control_pb2, job_pb2, state_pb2
from services.common.bus import Bus
from services.common.robot_description import build_urdf_text

DQ_TOLERANCE = 0.01
"""The controller bounds the joint speed *it predicts* to the datasheet's ``robot.dq_max`` exactly
(Del Prete, no margin); the simulated robot's speed may exceed it by a fraction of a percent (model
mismatch, the operator's push, which the bound does not foresee): up to 1 % is taken as within."""


def joint_limits(robot_cfg) -> tuple[np.ndarray, np.ndarray]:
    """Position limits of the arm joints, from the URDF the sim and the controller share."""
    limits = [(float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
              for j in ET.fromstring(build_urdf_text(robot_cfg)).iter("joint") if j.get("type") == "revolute"]
    return np.array([lo for lo, _ in limits[:7]]), np.array([hi for _, hi in limits[:7]])


@dataclass
class Worst:
    """Worst values in one window, as fractions of their limits (<= 1 is within) except q_out."""

    q_out: float = -np.inf   # rad beyond the position limits (<= 0: inside)
    dq: float = 0.0          # max |dq| / dq_max
    tau_cmd: float = 0.0     # max |tau| / tau_max commanded by the controller (cmd/torque)
    tau_applied: float = 0.0  # max |tau| / tau_max applied by the sim
    speed: float = 0.0       # max tool-tip speed / robot.tcp_speed_max
    dw_safe: float = 0.0     # max weight change per step while the safe weights ramp, / (dt / tau)
    at: dict = field(default_factory=dict)  # limit -> (sim step, job phase) of its worst value

    def respected(self) -> bool:
        return (self.q_out <= 0.0 and self.dq <= 1.0 + DQ_TOLERANCE and self.tau_cmd <= 1.0 + 1e-9
                and self.tau_applied <= 1.0 + 1e-9 and self.speed <= 1.0 and self.dw_safe <= 1.0 + 1e-6)

    def note(self, name: str, value: float, where: tuple) -> None:
        if value > getattr(self, name):
            setattr(self, name, value)
            self.at[name] = where

    def describe(self) -> str:
        tau = max(self.tau_cmd, self.tau_applied)
        text = (f"q {self.q_out * 1e3:+.1f} mrad, dq {self.dq:.3f}, tau {tau:.2f}, v {self.speed:.2f}, "
                f"dw {self.dw_safe:.2f}")
        if not self.respected():
            text += f"; worst at (step, phase): {self.at}"
        return text


@dataclass
class Timeline:
    """What happened when (wall clock: time.monotonic)."""

    alive: list = field(default_factory=list)        # (t, service, up)
    events: list = field(default_factory=list)       # (t, kind, phase, reason)
    outputs: dict = field(default_factory=lambda: defaultdict(list))  # stream -> [(t, step)]
    braking: list = field(default_factory=list)      # (t, step, braking, last command's step) on each change
    gaps: list = field(default_factory=list)         # (t, last step, step) of the sim's state stream
    safe: list = field(default_factory=list)         # (t, step, safe) on each change of safe_weights


class Watch:
    """Subscribes to everything the fault runner needs; ``begin(name)`` opens a new window."""

    def __init__(self, cfg, scene: str):
        self.cfg = cfg
        rc = cfg.robot
        self.q_lo, self.q_hi = joint_limits(rc)
        self.dq_max, self.tau_max = np.asarray(rc.dq_max), np.asarray(rc.tau_max)
        self.speed_max = rc.tcp_speed_max
        self.dw_rate = cfg.clock.dt / cfg.controller.safe_blend_tau
        self.dt = cfg.clock.dt
        self.cond = threading.Condition()
        self.window = "start"
        self.worst: dict[str, Worst] = {"start": Worst()}
        self.ramp_in = False  # set while the agents are away: the weights must ramp to safe smoothly
        self.phase = ""       # the job phase the controller tracks (for where a worst value was)
        self.timeline = Timeline()
        self._joint = (None, -1, None)      # (episode, step, braking)
        self._tip = None                     # (episode, step, position)
        self._command = -1                   # the newest step answered on cmd/torque
        self._status = (None, -1, None, None)  # (episode, step, weights, safe)
        self.bus = Bus("fault-probe", cfg, health=False)
        keys = self.bus.keys
        self.bus.subscribe(keys.joints, state_pb2.JointState, self._on_joints)
        self.bus.subscribe(keys.controller_status, control_pb2.ControllerStatus, self._on_status)
        self.bus.subscribe(keys.cmd_torque, control_pb2.TorqueCommand, self._on_command)
        self.bus.subscribe(keys.truth(scene), state_pb2.Truth, self._on_truth)
        self.bus.subscribe(keys.job_event, job_pb2.JobEvent, self._on_event)
        self.bus.subscribe(keys.job_target, job_pb2.JobTarget, self._output("job"))
        self.bus.subscribe(keys.operator_wrench, control_pb2.OperatorWrench, self._output("operator"))
        self.bus.subscribe(keys.key("agent_out", axis="*"), agent_pb2.AgentOutput, self._on_agent)
        self.bus.watch_alive(self._on_alive)

    def close(self) -> None:
        self.bus.close()

    # -- windows and waiting ---------------------------------------------------------------
    def begin(self, name: str) -> None:
        with self.cond:
            self.window = name
            self.worst[name] = Worst()

    def wait(self, predicate, timeout: float) -> bool:
        """Wait until ``predicate(timeline)`` holds (it is evaluated under the lock)."""
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self.timeline), timeout)

    def _w(self) -> Worst:
        return self.worst[self.window]

    # -- callbacks (Zenoh threads) -------------------------------------------------------------
    def _on_alive(self, name: str, up: bool) -> None:
        with self.cond:
            self.timeline.alive.append((time.monotonic(), name, up))
            self.cond.notify_all()

    def _on_event(self, msg, _key) -> None:
        with self.cond:
            self.timeline.events.append((time.monotonic(), job_pb2.JobEvent.Kind.Name(msg.kind), msg.phase,
                                         msg.reason))
            self.cond.notify_all()

    def _output(self, stream: str):
        def record(msg, _key) -> None:
            with self.cond:
                self.timeline.outputs[stream].append((time.monotonic(), msg.stamp.step))
                self.cond.notify_all()
        return record

    def _on_agent(self, msg, _key) -> None:
        with self.cond:
            self.timeline.outputs[f"agent-{msg.axis}"].append((time.monotonic(), msg.stamp.step))
            self.cond.notify_all()

    def _on_joints(self, msg, _key) -> None:
        q, dq, tau = np.array(msg.q), np.array(msg.dq), np.array(msg.tau)
        now = time.monotonic()
        with self.cond:
            w = self._w()
            step = msg.stamp.step
            where = (step, self.phase, msg.braking)
            w.note("q_out", float(np.max(np.maximum(self.q_lo - q, q - self.q_hi))), where)
            w.note("dq", float(np.max(np.abs(dq) / self.dq_max)), where)
            if len(tau) == 7:
                w.note("tau_applied", float(np.max(np.abs(tau) / self.tau_max)), where)
            episode, last, braking = self._joint
            if episode == msg.episode and step > last + 1:
                self.timeline.gaps.append((now, last, step))
            if msg.braking != braking:
                self.timeline.braking.append((now, step, msg.braking, self._command))
                self.cond.notify_all()
            self._joint = (msg.episode, max(step, last) if episode == msg.episode else step, msg.braking)

    def _on_command(self, msg, _key) -> None:
        tau = np.array(msg.tau)
        with self.cond:
            step = msg.stamp.step
            self._command = max(self._command, step)
            braking = self.timeline.braking
            # The sim's state and the controller's command come over two links, unordered: a
            # command the sim applied may reach this probe after the state that braked (a killed
            # controller's last ones, a loaded machine). It still counts as the last command.
            if braking and braking[-1][2] and braking[-1][3] < step < braking[-1][1]:
                t, braked_at, flag, _ = braking[-1]
                braking[-1] = (t, braked_at, flag, step)
            if len(tau) == 7:
                self._w().note("tau_cmd", float(np.max(np.abs(tau) / self.tau_max)),
                               (msg.stamp.step, self.phase))

    def _on_status(self, msg, _key) -> None:
        weights = np.array(msg.weights_local)
        now = time.monotonic()
        with self.cond:
            w = self._w()
            step = msg.stamp.step
            self.phase = msg.phase
            episode, last, prev, safe = self._status
            # statuses come every 10 steps: the mean rate between two is within the per-step bound
            span = step - last
            if (self.ramp_in and episode == msg.episode and 0 < span <= 10 and msg.safe_weights and safe
                    and prev is not None and len(weights) == 18):
                w.note("dw_safe", float(np.max(np.abs(weights - prev))) / (span * self.dw_rate),
                       (step, msg.phase))
            if msg.safe_weights != safe:
                self.timeline.safe.append((now, step, msg.safe_weights))
                self.cond.notify_all()
            self.timeline.outputs["controller"].append((now, step))  # one status per observation
            self.cond.notify_all()
            self._status = (msg.episode, step, weights, msg.safe_weights)

    def _on_truth(self, msg, _key) -> None:
        if len(msg.tool_tip.position) != 3:
            return
        p = np.array(msg.tool_tip.position)
        with self.cond:
            if self._tip is not None and self._tip[0] == msg.episode and msg.stamp.step > self._tip[1]:
                v = float(np.linalg.norm(p - self._tip[2])) / ((msg.stamp.step - self._tip[1]) * self.dt)
                self._w().note("speed", v / self.speed_max, (msg.stamp.step, self.phase))
            self._tip = (msg.episode, msg.stamp.step, p)

    # -- queries (call with or without the lock: they copy) -----------------------------------
    def last_step(self) -> int:
        """The newest sim step seen on ``state/joints``."""
        with self.cond:
            return self._joint[1]

    def overall(self) -> Worst:
        with self.cond:
            worst = list(self.worst.values())
        total = Worst()
        for w in worst:
            for name, where in w.at.items():
                total.note(name, getattr(w, name), where)
        return total
