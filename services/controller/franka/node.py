"""The controller on a real arm: libfranka's loop in this process, everything else on the bus.

:class:`FrankaNode` wires the bus to a :class:`~services.controller.franka.loop.FrankaLoop`:

- in: ``agent/<axis>/out`` (validated as on the simulator: the axis, the simplex, f_d's bound, an
  observation this controller sent), ``job/target`` (within ``controller.target_max_distance``
  of the tool), ``state/ft`` (the F/T service, ``a3cqp ftsensor``) and ``robot/control``
  (``a3cqp recover``), each into a lock-free latest value;
- out, from a publisher thread fed by the loop: ``state/joints`` at 1 kHz (the keys the
  simulator publishes, so the agents, jobs, dashboard and recorder work unchanged), ``agent/obs``
  and ``controller/status`` at 100 Hz, ``robot/status`` at 10 Hz, ``robot/fault`` on change.
"""

from __future__ import annotations

import collections
import logging
import sys
import threading
import time

from a3cqp.v1 import agent_pb2, job_pb2, robot_pb2, state_pb2
from services.common.bus import Bus
from services.common.codec import Rejected
from services.common.keys import AXES
from services.controller.answers import agent_output_problem
from services.controller.franka.loop import FrankaLoop, LoopInputs, raise_priority
from services.controller.messages import ContactPeaks, observation_message, status_message

log = logging.getLogger("a3cqp.franka")
SCENE = "fr3"
KEEP_OBSERVATIONS = 8  # an answer must answer one of the last 8 observations sent (80 ms)


class _ModelView:
    """What status_message reads of the model, as it was at the step (the loop goes on)."""

    __slots__ = ("q", "oMf")

    def __init__(self, q, oMf):
        self.q, self.oMf = q, oMf


class FrankaNode:
    def __init__(self, cfg, bus: Bus, franka_module=None):
        self.cfg, self.bus = cfg, bus
        self.inputs = LoopInputs()
        self.queue: collections.deque = collections.deque(maxlen=cfg.franka.publish_queue)
        self.produced = 0
        self.loop = FrankaLoop(cfg, self.inputs, self._hand_off, franka_module)
        self.dt = cfg.clock.dt
        self.episode = 1
        self.sent: collections.deque = collections.deque(maxlen=KEEP_OBSERVATIONS)
        self.tcp = None
        self.peaks = ContactPeaks(cfg.clock.agent_decimation)
        self.fd_max = cfg.controller.fd_max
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
        bus.level("publish_backlog", lambda: len(self.queue))

    # -- bus -> loop ---------------------------------------------------------------------------
    def _check_answer(self, msg) -> None:
        if msg.stamp.step not in self.sent:
            last = self.sent[-1] if self.sent else None
            raise Rejected(f"answers step {msg.stamp.step}, not one of the last {KEEP_OBSERVATIONS} "
                           f"observations sent (the last: {last})")

    def _on_agent(self, msg, key) -> None:
        axis = key.split("/")[-2]
        problem = agent_output_problem(msg, axis, self.fd_max)
        if problem:
            self.bus.reject(key, problem)
            return
        self.inputs.agents[axis].set((msg.stamp.step, msg.w1, msg.w2, msg.w3, msg.f_d))

    def _on_target(self, msg, key) -> None:
        import numpy as np

        position = np.array(msg.pose.position)
        if self.tcp is not None:
            distance = float(np.linalg.norm(position - self.tcp))
            if distance > self.cfg.controller.target_max_distance:
                self.bus.reject(key, f"target {distance:.2f} m from the tool")
                return
        self.inputs.target.set((msg.stamp.step, (position, np.array(msg.pose.quaternion)), msg.phase))

    def _on_ft(self, msg, _key) -> None:
        import numpy as np

        self.inputs.ft.set(np.array(msg.wrench[:]))

    def _on_control(self, msg, key) -> None:
        if msg.command != "recover":
            self.bus.reject(key, f"unknown command {msg.command!r} (known: recover)")
            return
        log.info("franka: recover requested on the bus")
        self.inputs.recover.set()

    # -- loop -> bus -----------------------------------------------------------------------------
    def _hand_off(self, item) -> None:
        self.queue.append(item)  # atomic; the oldest falls out when the publisher is behind
        self.produced += 1

    def publish_forever(self, stop: threading.Event) -> None:
        """Drain the loop's hand-off into messages (this thread, never the loop's)."""
        consumed = 0
        next_status = time.monotonic()
        queue, handlers = self.queue, {"joints": self._joints, "step": self._step, "fault": self._fault}
        while not stop.is_set():
            while queue:
                item = queue.popleft()
                consumed += 1
                handlers[item[0]](*item[1:])
            dropped = self.produced - consumed - len(queue)
            if dropped > 0:
                self.bus.counters.add("publish_dropped", dropped)
                consumed += dropped
            now = time.monotonic()
            if now >= next_status:
                next_status = now + self.cfg.franka.status_period_s
                self._robot_status()
            time.sleep(0.001)

    def _joints(self, step, q, dq, tau_ext, tau) -> None:
        msg = state_pb2.JointState(q=q.tolist(), dq=dq.tolist(), tau_ext=tau_ext.tolist(), tau=tau.tolist(),
                                   episode=self.episode, scene=SCENE)
        msg.stamp.step, msg.stamp.sim_time = step, step * self.dt
        self.pub_joints.put(msg)
        self.bus.set_step(step, step * self.dt)

    def _step(self, step, r, q, oMf, phase, x_d) -> None:
        sim_time = step * self.dt
        self.tcp = oMf.translation.copy()
        self.peaks.add(r.f_env_L)
        self.sent.append(step)
        self.pub_obs.put(observation_message(step, sim_time, r, self.cfg.controller, self.episode))
        self.pub_status.put(status_message(step, sim_time, r, _ModelView(q, oMf), phase, self.episode, x_d,
                                           self.peaks.take()))

    def _fault(self, step, kind, detail, errors, cleared) -> None:
        msg = robot_pb2.RobotFault(kind=kind, detail=detail, errors=errors, cleared=cleared, step=step)
        msg.stamp.step, msg.stamp.sim_time = step, step * self.dt
        self.pub_fault.put(msg)
        self.bus.counters.add("recoveries" if cleared else f"faults/{kind}")
        self._robot_status()

    def _robot_status(self) -> None:
        fig = self.loop.figures
        p50, p99 = fig.compute_percentiles_us()
        msg = robot_pb2.RobotStatus(
            state=fig.state, cycles=fig.cycles, success_rate=fig.success_rate,
            success_rate_min=fig.take_min(), compute_p50_us=p50, compute_p99_us=p99, faults=fig.faults,
            recoveries=fig.recoveries, ft_available=fig.ft_available,
            contract_limited=self.loop.contract.limited, robot=self.cfg.franka.address)
        msg.stamp.step, msg.stamp.sim_time = self.loop.step, self.loop.step * self.dt
        self.pub_robot.put(msg)


def run(cfg, stop: threading.Event) -> int:
    """The controller process on a real arm, until ``stop``."""
    from services.common.robots.fr3_description import franka_config

    cfg = franka_config(cfg)
    sys.setswitchinterval(cfg.franka.gil_switch_interval_s)  # the loop gets the interpreter back at once
    # Every thread of this process (the bus's, the publisher) one step below the loop: a thread that holds
    # the interpreter when the loop wakes is never preempted by the other services (priority inversion).
    if raise_priority(max(cfg.franka.loop_priority - 1, 0)):
        log.info("controller: SCHED_FIFO %d for the loop, %d for its helper threads",
                 cfg.franka.loop_priority, cfg.franka.loop_priority - 1)
    with Bus("controller", cfg, announce=False) as bus:
        node = FrankaNode(cfg, bus)
        publisher = threading.Thread(target=node.publish_forever, args=(stop,), name="franka-publisher",
                                     daemon=True)
        publisher.start()
        bus.announce()
        log.info("controller: driving the FR3 at %s through libfranka", cfg.franka.address)
        node.loop.run(stop)
        publisher.join(timeout=2.0)
    return 0
