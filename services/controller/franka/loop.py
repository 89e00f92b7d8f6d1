"""libfranka's 1 kHz torque loop, hosted by the controller process (no bus inside).

Each cycle: ``readOnce()`` -> the controller's step (the same :class:`QPController` as on the
simulator) -> the command contract -> ``writeOnce(Torques)``. Its inputs (the agents' weights and
f_d, the job's target, the F/T reading) are :class:`~services.controller.franka.latest.LatestValue` s that the
bus callbacks fill; its outputs go to ``publish`` (a bounded hand-off to a publisher thread), so the
loop never waits on the bus.

libfranka's torque command excludes gravity (the arm compensates it): the loop sends the
controller's torque minus Pinocchio's g(q) of the same model (arm + sensor + tool, whose load is
given to the arm with ``set_load``). ``tau_ext`` is the negated ``tau_ext_hat_filtered`` (libfranka
reports the torque the robot exerts on its environment; the controller takes the one the
environment exerts on the robot).

A fault (a libfranka exception, a contract violation) ends the motion cleanly, is reported to
``publish`` and waits for a recovery: ``recover`` (set by ``robot/control``) or, with
``franka.auto_recover``, at once. A recovery restarts torque control holding the current pose.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from services.common.keys import AXES
from services.controller.franka.contract import CommandContract, ContractViolation
from services.controller.franka.latest import LatestValue

log = logging.getLogger("a3cqp.franka")


@dataclass
class LoopInputs:
    """What the bus gives the loop: the latest of each, none of them ever waited for."""

    agents: dict = field(default_factory=lambda: {axis: LatestValue() for axis in AXES})  # (step, w1..f_d)
    target: LatestValue = field(default_factory=LatestValue)  # (step, (pos, quat), phase)
    ft: LatestValue = field(default_factory=LatestValue)  # wrench (6), sensor frame
    recover: threading.Event = field(default_factory=threading.Event)


@dataclass
class LoopFigures:
    """The loop's own figures, written by the loop, read by the publisher thread."""

    cycles: int = 0
    faults: int = 0
    recoveries: int = 0
    state: str = "stopped"
    success_rate: float = 0.0
    success_rate_min: float = 1.0  # since the last take_min()
    ft_available: bool = False
    compute_s: np.ndarray = field(default_factory=lambda: np.zeros(10_000))  # ring of the last cycles

    def take_min(self) -> float:
        value, self.success_rate_min = self.success_rate_min, 1.0
        return value

    def compute_percentiles_us(self) -> tuple[float, float]:
        n = min(self.cycles, len(self.compute_s))
        if n == 0:
            return 0.0, 0.0
        p50, p99 = np.percentile(self.compute_s[:n], [50, 99])
        return float(p50 * 1e6), float(p99 * 1e6)


def fault_kind(exc: BaseException) -> str:
    """The fault's kind for ``robot/fault`` from a libfranka exception or a contract violation."""
    if isinstance(exc, ContractViolation):
        return exc.kind
    text = str(exc)
    if "communication_constraints_violation" in text:
        return "communication"
    if "reflex" in text:
        return "reflex"
    if type(exc).__name__ == "NetworkException":
        return "connection"
    return "other"


def fold_force_control_into_ik(weights: np.ndarray, f_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Without an F/T measurement FC is off: each axis's w3 goes to IK, f_d to 0."""
    out = weights.copy()
    out[:, 0] += out[:, 2]
    out[:, 2] = 0.0
    return out, np.zeros_like(f_d)


def raise_priority(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` for the calling thread (and the threads it starts later), if allowed."""
    if not priority:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        log.warning("franka: SCHED_FIFO priority %d not allowed (%s): normal priority", priority, exc)
        return False
    return True


class FrankaLoop:
    """The loop and its recoveries; ``run(stop)`` returns when ``stop`` is set."""

    def __init__(self, cfg, inputs: LoopInputs, publish, franka_module=None):
        from services.controller.controller import QPController

        if franka_module is None:
            import pylibfranka as franka_module
        self.franka = franka_module
        self.cfg, self.inputs, self.publish = cfg, inputs, publish
        self.fcfg = fc = cfg.franka
        self.ctrl = QPController(cfg)
        self.dt = cfg.clock.dt
        self.decimation = cfg.clock.agent_decimation
        m = self.ctrl.model
        self.contract = CommandContract(cfg.robot.tau_max, fc.tau_rate_max, fc.tau_rate_share, self.dt,
                                        m.q_min, m.q_max, fc.q_guard, cfg.robot.dq_max, fc.dq_guard_share)
        self.figures = LoopFigures()
        self.step = 0
        self.robot = None
        self._agent_key = None
        self._weights = np.tile([1.0, 0.0, 0.0], (6, 1))
        self._f_d = np.zeros(6)
        self._no_ft = fold_force_control_into_ik(self._weights, self._f_d)
        self._x_d = None
        self._phase = ""
        self._ft_warned = False
        self._auto_recoveries = 0

    # -- connection --------------------------------------------------------------------------
    def connect(self):
        f, fc = self.franka, self.fcfg
        realtime = f.RealtimeConfig.kEnforce if fc.realtime == "enforce" else f.RealtimeConfig.kIgnore
        robot = f.Robot(fc.address, realtime)
        robot.set_collision_behavior(list(fc.lower_torque_thresholds), list(fc.upper_torque_thresholds),
                                     list(fc.lower_force_thresholds), list(fc.upper_force_thresholds))
        from services.common.robots.fr3_description import tool_load

        mass, com, inertia = tool_load(self.cfg.robot)
        robot.set_load(mass, com.tolist(), inertia.flatten(order="F").tolist())
        self.robot = robot
        log.info("franka: connected to %s (realtime %s), collision thresholds %s N", fc.address,
                 fc.realtime, list(fc.upper_force_thresholds[:3]))
        return robot

    # -- one motion ----------------------------------------------------------------------------
    def _agents_at(self, step: int) -> tuple[np.ndarray, np.ndarray, bool]:
        """The agents' weights and f_d (a new array only when an answer changed), and whether fresh."""
        items = [latest.get() for latest in self.inputs.agents.values()]
        if any(item is None for item in items):
            return self._weights, self._f_d, False
        answers = [value for _, value in items]
        key = tuple(id(a) for a in answers)
        if key != self._agent_key:
            self._agent_key = key
            values = np.array([a[1:] for a in answers])
            self._weights, self._f_d = values[:, :3].copy(), values[:, 3].copy()
            self._no_ft = fold_force_control_into_ik(self._weights, self._f_d)
        oldest = min(a[0] for a in answers)
        return self._weights, self._f_d, step - oldest <= self.cfg.clock.agent_stale_steps + self.decimation

    def _target(self):
        item = self.inputs.target.get()
        if item is not None:
            _, (_, x_d, phase) = item
            self._x_d, self._phase = x_d, phase
        return self._x_d

    def _ft(self, now: float):
        item = self.inputs.ft.get()
        fresh = item is not None and now - item[0] <= self.fcfg.ft_timeout_s
        self.figures.ft_available = fresh
        if not fresh and not self._ft_warned:
            log.warning("franka: no F/T measurement (none within %.0f ms): force control is off, the "
                        "agents see no contact", 1e3 * self.fcfg.ft_timeout_s)
        self._ft_warned = not fresh
        return item[1] if fresh else None

    def cycle(self, state) -> np.ndarray:
        """The torque (gravity excluded) for one robot state; raises ContractViolation."""
        fig, step = self.figures, self.step
        q, dq = np.array(state.q), np.array(state.dq)
        self.contract.check_state(q, dq)
        tau_ext = -np.array(state.tau_ext_hat_filtered)
        weights, f_d, fresh = self._agents_at(step)
        wrench = self._ft(time.monotonic())
        if wrench is None:
            weights, f_d = self._no_ft if fresh else (weights, f_d)
            wrench = _ZERO6
        r = self.ctrl.step(q, dq, tau_ext, wrench, self._target(), weights, f_d, fresh=fresh,
                           f_env_in_sensor=True)
        tau = self.contract.command(r.tau - self.ctrl.model.data.g)
        if step % self.fcfg.joints_decimation == 0:
            self.publish(("joints", step, q, dq, tau_ext, tau))
        if step % self.decimation == 0:
            m = self.ctrl.model
            self.publish(("step", step, r, q, m.oMf.copy(), self._phase, self._x_d))
        rate = state.control_command_success_rate
        fig.success_rate = rate
        if self._cycle_in_motion > self.fcfg.warmup_cycles and rate < fig.success_rate_min:
            fig.success_rate_min = rate
        return tau

    def _motion(self, stop: threading.Event) -> None:
        """One torque-control motion until ``stop`` or a fault (raised)."""
        f, fig = self.franka, self.figures
        self.ctrl.reset()
        self.contract.reset()
        self._x_d = None  # hold the current pose until the job sends a target from there
        self.inputs.target.clear()
        control = self.robot.start_torque_control()
        fig.state = "running"
        self._cycle_in_motion = 0
        ring = fig.compute_s
        try:
            while not stop.is_set():
                state, _ = control.readOnce()
                t0 = time.perf_counter()
                tau = self.cycle(state)
                command = f.Torques(tau.tolist())
                ring[fig.cycles % len(ring)] = time.perf_counter() - t0
                control.writeOnce(command)
                fig.cycles += 1
                self.step += 1
                self._cycle_in_motion += 1
        except ContractViolation:
            self._stop_cleanly(control)
            raise
        if stop.is_set():
            self._stop_cleanly(control)

    def _stop_cleanly(self, control) -> None:
        """Bring the command to zero within the rate limit, then finish the motion."""
        f = self.franka
        try:
            for _ in range(1000):
                control.readOnce()
                tau, done = self.contract.stopping()
                command = f.Torques(tau.tolist())
                if done:
                    command.motion_finished = True
                    control.writeOnce(command)
                    return
                control.writeOnce(command)
        except Exception as exc:  # the motion ended by itself (a reflex during the stop)
            log.warning("franka: the stop ended early: %s", exc)

    # -- the whole life --------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        fig = self.figures
        raise_priority(self.fcfg.loop_priority)
        while not stop.is_set():
            try:
                if self.robot is None:
                    self.connect()
                self._motion(stop)
            except Exception as exc:  # a libfranka fault or the contract: report, wait, recover
                if stop.is_set():
                    break
                fig.faults += 1
                fig.state = "fault"
                kind = fault_kind(exc)
                log.error("franka: fault (%s) at cycle %d: %s", kind, self.step, exc)
                self.publish(("fault", self.step, kind, str(exc), self._errors(), False))
                if kind == "connection":
                    self.robot = None
                if not self._await_recovery(stop):
                    break
                self._recover(stop)
        fig.state = "stopped"

    def _errors(self) -> list[str]:
        """libfranka's active error flags, by name (empty if the arm cannot be read)."""
        try:
            errors = self.robot.read_once().last_motion_errors
        except Exception:
            return []
        names = [n for n in dir(errors) if not n.startswith("_")]
        return [n for n in names if getattr(errors, n, False) is True]

    def _await_recovery(self, stop: threading.Event) -> bool:
        fc = self.fcfg
        if fc.auto_recover and self._auto_recoveries < fc.auto_recover_max:
            self._auto_recoveries += 1
            return not stop.wait(fc.recover_settle_s)
        log.info("franka: waiting for `a3cqp recover`")
        while not stop.is_set():
            if self.inputs.recover.wait(0.1):
                self.inputs.recover.clear()
                self._auto_recoveries = 0
                return True
        return False

    def _recover(self, stop: threading.Event) -> None:
        fig = self.figures
        fig.state = "recovering"
        try:
            if self.robot is None:
                self.connect()
            self.robot.automatic_error_recovery()
        except Exception as exc:
            log.error("franka: recovery failed: %s", exc)
            self.robot = None
            stop.wait(self.fcfg.recover_settle_s)
            return
        fig.recoveries += 1
        log.info("franka: recovered; torque control restarts holding the current pose")
        self.publish(("fault", self.step, "", "recovered", [], True))


_ZERO6 = np.zeros(6)
