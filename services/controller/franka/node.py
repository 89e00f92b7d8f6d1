"""The controller on a real arm: libfranka's loop in a process of its own, this one on the bus.

:class:`FrankaNode` is the bus side. It starts the loop's process (:mod:`.loop_process`) and
links it through a shared channel (:mod:`.shared`):

- in: ``agent/<axis>/out`` (validated as on the simulator: the axis, the simplex, f_d's bound, an
  observation this controller sent), ``job/target`` (within ``controller.target_max_distance``
  of the tool), ``state/ft`` (the F/T service, ``a3cqp ftsensor``) and ``robot/control``
  (``a3cqp recover``), each written into the channel as the latest value;
- out: from the channel's ring, ``state/joints`` (the key the simulator publishes, so the agents,
  jobs, dashboard and recorder work unchanged), ``agent/obs`` and ``controller/status`` at 100 Hz;
  ``robot/status`` at 10 Hz and ``robot/fault`` on change.

If the loop's process dies, this one publishes the fault and exits with an error (``a3cqp up``
restarts the controller); if this one dies, the loop's process stops the motion cleanly.
"""

from __future__ import annotations

import logging
import multiprocessing
import queue
import threading
import time

import numpy as np
import pinocchio as pin

from a3cqp.v1 import agent_pb2, job_pb2, robot_pb2, state_pb2
from services.common.bus import Bus
from services.common.codec import Rejected
from services.common.keys import AXES
from services.controller.franka.loop_process import loop_main
from services.controller.franka.shared import (
    JOINTS_LAYOUT,
    KIND_JOINTS,
    RECORD_HEAD,
    STATES,
    STEP_LAYOUT,
    SharedChannel,
    monotonic,
    unpack,
)
from services.controller.inputs import agent_output_problem, target_problem
from services.controller.messages import ContactPeaks, observation_message, status_message

log = logging.getLogger("a3cqp.franka")
SCENE = "fr3"
DRAIN_PERIOD_S = 0.001
# More records than this waiting (50 ms of the loop) and the bus side publishes only the newest step
# record and the last joints: an observation the agents would answer late is of no use to the loop
# (their answer would be stale), and the counters say what was skipped.
CATCH_UP_RECORDS = 50
CATCH_UP_JOINTS = 10


class _ModelView:
    """What status_message reads of the model, as it was at the step."""

    __slots__ = ("q", "oMf")

    def __init__(self, q, oMf):
        self.q, self.oMf = q, oMf


class FrankaNode:
    def __init__(self, cfg, bus: Bus):
        self.cfg, self.bus = cfg, bus
        fc = cfg.franka
        self.dt = cfg.clock.dt
        self.episode = 1
        self.channel = SharedChannel.create(fc.publish_queue)
        self.events = multiprocessing.get_context("spawn").Queue()
        self.process = None
        self.tail = 0
        self.phase = ""
        keep = fc.answer_max_age_steps // cfg.clock.agent_decimation + 1
        self.sent: list[int] = []  # the observations sent, the last ``keep``
        self.keep = keep
        self.tcp = None
        self.peaks = ContactPeaks(cfg.clock.agent_decimation)
        self.fd_max = cfg.controller.fd_max
        self._slot_locks = {name: threading.Lock() for name in (*AXES, "target", "ft")}
        keys = bus.keys
        self.pub_joints = bus.publisher(keys.joints)
        self.pub_obs = bus.publisher(keys.agent_obs)
        self.pub_status = bus.publisher(keys.controller_status)
        self.pub_robot = bus.publisher(keys.robot_status)
        self.pub_fault = bus.publisher(keys.robot_fault)
        bus.subscribe(keys.ft, state_pb2.FtWrench, self._on_ft)
        bus.subscribe(keys.job_target, job_pb2.JobTarget, self._on_target, check=self._check_answer)
        for axis in AXES:
            bus.subscribe(keys.agent_out(axis), agent_pb2.AgentOutput, self._on_agent,
                          check=self._check_answer)
        bus.subscribe(keys.robot_control, robot_pb2.RobotControl, self._on_control)
        for figure in ("cycles", "success_rate", "faults", "contract_limited"):  # in health/controller too
            bus.level(f"robot/{figure}", lambda name=figure: self._figure(name))
        bus.level("publish_backlog", lambda: self._figure("head") - self.tail)  # records not yet published

    def start_loop(self) -> None:
        self.process = multiprocessing.get_context("spawn").Process(
            target=loop_main, name="a3cqp-franka-loop",
            args=(self.cfg, self.channel.name, self.channel.ring, self.events, log.getEffectiveLevel()))
        self.process.start()

    def _figure(self, name: str) -> float:
        """A figure of the loop, 0 once the channel is closed (the health thread outlives it briefly)."""
        return 0.0 if self.channel.figures is None else self.channel.figure(name)

    # -- bus -> channel ------------------------------------------------------------------------
    def _write(self, slot_name: str, slot: np.ndarray, values) -> None:
        with self._slot_locks[slot_name]:
            SharedChannel.write_slot(slot, values)

    def _check_answer(self, msg) -> None:
        if msg.stamp.step not in self.sent:
            last = self.sent[-1] if self.sent else None
            raise Rejected(f"answers step {msg.stamp.step}, not one of the last {self.keep} observations "
                           f"sent (the last: {last})")

    def _on_agent(self, msg, key) -> None:
        axis = key.split("/")[-2]
        problem = agent_output_problem(msg, axis, self.fd_max)
        if problem:
            self.bus.reject(key, problem)
            return
        self._write(axis, self.channel.agents[AXES.index(axis)],
                    (msg.stamp.step, msg.w1, msg.w2, msg.w3, msg.f_d))

    def _on_target(self, msg, key) -> None:
        position = np.array(msg.pose.position)
        problem = target_problem(position, self.tcp, self.cfg.controller.target_max_distance)
        if problem:
            self.bus.reject(key, problem)
            return
        self.phase = msg.phase
        self._write("target", self.channel.target, (msg.stamp.step, *position, *msg.pose.quaternion))

    def _on_ft(self, msg, _key) -> None:
        self._write("ft", self.channel.ft, (monotonic(), *msg.wrench))

    def _on_control(self, msg, key) -> None:
        if msg.command != "recover":
            self.bus.reject(key, f"unknown command {msg.command!r} (known: recover)")
            return
        log.info("franka: recover requested on the bus")
        self.channel.raise_flag("recover")

    # -- channel -> bus --------------------------------------------------------------------------
    def serve(self, stop: threading.Event) -> int:
        """Drain the channel into messages until ``stop`` (0) or the loop's process exits (1)."""
        next_status = time.monotonic()
        try:
            while not stop.is_set():
                self._drain()
                if not self.process.is_alive():
                    self._drain()
                    log.error("franka: the loop's process exited (code %s)", self.process.exitcode)
                    self._fault(self.sent[-1] if self.sent else 0, "other",
                                f"the loop's process exited with code {self.process.exitcode}", [], False)
                    return 1
                now = time.monotonic()
                if now >= next_status:
                    next_status = now + self.cfg.franka.status_period_s
                    self._robot_status()
                time.sleep(DRAIN_PERIOD_S)
            return 0
        finally:
            self.channel.raise_flag("stop")
            self.process.join(timeout=5.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()
            self._drain()
            self.channel.close()

    def _drain(self) -> None:
        records, self.tail, lost = self.channel.take(self.tail)
        if lost:
            self.bus.counters.add("publish_dropped", lost)
        if len(records) > CATCH_UP_RECORDS:  # behind (a busy machine): the newest step, the last joints
            steps = [r for r in records if r[1] != KIND_JOINTS][-1:]
            joints = [r for r in records if r[1] == KIND_JOINTS][-CATCH_UP_JOINTS:]
            self.bus.counters.add("publish_skipped", len(records) - len(steps) - len(joints))
            records = sorted(steps + joints, key=lambda r: r[0])
        for record in records:
            step, row = int(record[2]), record[RECORD_HEAD:]
            if record[1] == KIND_JOINTS:
                self._joints(step, unpack(JOINTS_LAYOUT, row))
            else:
                self._step(step, unpack(STEP_LAYOUT, row))
        while True:
            try:
                _, *event = self.events.get_nowait()
            except queue.Empty:
                break
            self._fault(*event)

    def _joints(self, step: int, j) -> None:
        msg = state_pb2.JointState(q=j.q.tolist(), dq=j.dq.tolist(), tau_ext=j.tau_ext.tolist(),
                                   tau=j.tau.tolist(), episode=self.episode, scene=SCENE)
        msg.stamp.step, msg.stamp.sim_time = step, step * self.dt
        self.pub_joints.put(msg)
        self.bus.set_step(step, step * self.dt)

    def _step(self, step: int, r) -> None:
        sim_time = step * self.dt
        oMf = pin.XYZQUATToSE3(r.pose)
        self.tcp = oMf.translation.copy()
        self.peaks.add(r.f_env_L)
        self.sent = [*self.sent[-(self.keep - 1):], step]
        x_d = None if np.isnan(r.x_d[0]) else (r.x_d[:3], r.x_d[3:])
        self.pub_obs.put(observation_message(step, sim_time, r, self.cfg.controller, self.episode))
        self.pub_status.put(status_message(step, sim_time, r, _ModelView(r.q, oMf), self.phase, self.episode,
                                           x_d, self.peaks.take()))
        self.bus.set_step(step, sim_time)

    def _fault(self, step, kind, detail, errors, cleared) -> None:
        msg = robot_pb2.RobotFault(kind=kind, detail=detail, errors=errors, cleared=cleared, step=step)
        msg.stamp.step, msg.stamp.sim_time = step, step * self.dt
        self.pub_fault.put(msg)
        self.bus.counters.add("recoveries" if cleared else f"faults/{kind}")
        self._robot_status()

    def _robot_status(self) -> None:
        ch = self.channel
        cycles = int(ch.figure("cycles"))
        n = min(cycles, len(ch.compute))
        p50, p99 = (np.percentile(ch.compute[:n], [50, 99]) * 1e6) if n else (0.0, 0.0)
        rate_min = ch.figure("success_rate_min")
        ch.set_figure("min_epoch", ch.figure("min_epoch") + 1)  # the loop starts a new minimum
        msg = robot_pb2.RobotStatus(
            state=STATES[int(ch.figure("state"))], cycles=cycles, success_rate=ch.figure("success_rate"),
            success_rate_min=rate_min, compute_p50_us=float(p50), compute_p99_us=float(p99),
            faults=int(ch.figure("faults")), recoveries=int(ch.figure("recoveries")),
            ft_available=bool(ch.figure("ft_available")), contract_limited=int(ch.figure("contract_limited")),
            robot=self.cfg.franka.address)
        step = self.sent[-1] if self.sent else 0
        msg.stamp.step, msg.stamp.sim_time = step, step * self.dt
        self.pub_robot.put(msg)


def run(cfg, stop: threading.Event) -> int:
    """The controller process on a real arm, until ``stop``."""
    from services.common.robots.fr3_description import franka_config

    cfg = franka_config(cfg)
    with Bus("controller", cfg, announce=False) as bus:
        node = FrankaNode(cfg, bus)
        node.start_loop()
        bus.announce()
        log.info("controller: driving the FR3 at %s through libfranka (the loop in process %d)",
                 cfg.franka.address, node.process.pid)
        return node.serve(stop)
