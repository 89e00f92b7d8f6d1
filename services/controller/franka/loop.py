"""libfranka's 1 kHz torque loop (no bus here: :mod:`.loop_process` runs it in a process of its own).

Each cycle: ``readOnce()`` -> the controller's step (the same as on the
simulator) -> the command contract -> ``writeOnce(Torques)``. Its inputs (the agents' weights and
f_d, the job's target, the F/T reading) are the latest values of the shared channel
(:mod:`.shared`) that the bus side fills; its outputs go into the channel's ring. It never waits on
the bus side.

libfranka's torque command excludes gravity (the arm compensates it): the loop sends the
controller's torque minus Pinocchio's g(q) of the same model (arm + sensor + tool, whose load is
given to the arm with ``set_load``). ``tau_ext`` is the negated ``tau_ext_hat_filtered``
(libfranka reports the torque the robot exerts on its environment; the controller takes the one the
environment exerts on the robot).

A fault (a libfranka exception, a contract violation) ends the motion cleanly, is reported through
``events`` and waits for a recovery: the channel's recover flag (``robot/control``, ``a3cqp
recover``) or, with ``franka.auto_recover``, at once. A recovery restarts torque control holding
the current pose: targets the job sent before it are ignored.
"""

from __future__ import annotations

import gc
import logging
import os
import time

import numpy as np

from services.controller.franka.contract import CommandContract, ContractViolation
from services.controller.franka.shared import (
    KIND_JOINTS,
    KIND_STEP,
    STATES,
    STEP_LAYOUT,
    SharedChannel,
    pack,
)

log = logging.getLogger("a3cqp.franka")
_NO_TARGET = np.full(7, np.nan)
_ZERO6 = np.zeros(6)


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
    """The loop and its recoveries; :meth:`run` returns when the channel's stop flag is raised.
    ``events(item)`` reports faults and recoveries (rare: a queue to the bus side)."""

    def __init__(self, cfg, channel: SharedChannel, events, franka_module=None):
        from services.controller.controller import make_controller

        if franka_module is None:
            import pylibfranka as franka_module
        self.franka = franka_module
        self.cfg, self.channel, self.events = cfg, channel, events
        self.fcfg = fc = cfg.franka
        self.ctrl = make_controller(cfg)
        self.dt = cfg.clock.dt
        self.decimation = cfg.clock.agent_decimation
        m = self.ctrl.model
        self.contract = CommandContract(cfg.robot.tau_max, fc.tau_rate_max, fc.tau_rate_share, self.dt,
                                        m.q_min, m.q_max, fc.q_guard, cfg.robot.dq_max, fc.dq_guard_share)
        self.step = 0
        self.robot = None
        self._agent_key = None
        self._weights = np.tile([1.0, 0.0, 0.0], (6, 1))
        self._f_d = np.zeros(6)
        self._no_ft = fold_force_control_into_ik(self._weights, self._f_d)
        self._target_seq = 0.0      # the last target slot read
        self._target_floor = 0.0    # targets up to this sequence number were sent before the motion
        self._x_d = None
        self._ft_warned = False
        self._recover_seen = channel.flag("recover")
        self._auto_recoveries = 0
        self._cycle_in_motion = 0
        self._min_epoch = 0.0

    # -- connection --------------------------------------------------------------------------
    def connect(self):
        from services.common.robots.fr3_description import tool_load

        f, fc = self.franka, self.fcfg
        realtime = f.RealtimeConfig.kEnforce if fc.realtime == "enforce" else f.RealtimeConfig.kIgnore
        robot = f.Robot(fc.address, realtime)
        robot.set_collision_behavior(list(fc.lower_torque_thresholds), list(fc.upper_torque_thresholds),
                                     list(fc.lower_force_thresholds), list(fc.upper_force_thresholds))
        mass, com, inertia = tool_load(self.cfg.robot)
        robot.set_load(mass, com.tolist(), inertia.flatten(order="F").tolist())
        self.robot = robot
        log.info("franka: connected to %s (realtime %s), collision thresholds %s N", fc.address,
                 fc.realtime, list(fc.upper_force_thresholds[:3]))
        return robot

    # -- the inputs, latest values of the channel ---------------------------------------------------
    def _agents_at(self, step: int) -> tuple[np.ndarray, np.ndarray, bool]:
        """The agents' weights and f_d (a new array only when an answer changed), and whether fresh."""
        rows = [SharedChannel.read_slot(slot) for slot in self.channel.agents]
        if any(row is None for row in rows):
            return self._weights, self._f_d, False
        key = tuple(row[0] for row in rows)
        if key != self._agent_key:
            self._agent_key = key
            values = np.array([row[2:] for row in rows])
            self._weights, self._f_d = values[:, :3].copy(), values[:, 3].copy()
            self._no_ft = fold_force_control_into_ik(self._weights, self._f_d)
        oldest = min(row[1] for row in rows)
        return self._weights, self._f_d, step - oldest <= self.fcfg.answer_max_age_steps

    def _target(self):
        row = SharedChannel.read_slot(self.channel.target)
        if row is not None and row[0] != self._target_seq and row[0] > self._target_floor:
            self._target_seq = row[0]
            self._x_d = (row[2:5].copy(), row[5:9].copy())  # a new object: the controller validates it
        return self._x_d

    def _ft(self, now: float):
        row = SharedChannel.read_slot(self.channel.ft)
        fresh = row is not None and now - row[1] <= self.fcfg.ft_timeout_s
        self.channel.set_figure("ft_available", float(fresh))
        if not fresh and not self._ft_warned:
            log.warning("franka: no F/T measurement (none within %.0f ms): force control is off, the "
                        "agents see no contact", 1e3 * self.fcfg.ft_timeout_s)
        self._ft_warned = not fresh
        return row[2:] if fresh else None

    # -- one cycle, one motion ---------------------------------------------------------------------
    def cycle(self, state) -> np.ndarray:
        """The torque (gravity excluded) for one robot state; raises ContractViolation."""
        channel, step = self.channel, self.step
        q, dq = np.array(state.q), np.array(state.dq)
        tau_ext = -np.array(state.tau_ext_hat_filtered)
        self.contract.check_state(q, dq, tau_ext)
        weights, f_d, fresh = self._agents_at(step)
        wrench = self._ft(time.monotonic())
        if wrench is None:
            weights, f_d = self._no_ft if fresh else (weights, f_d)
            wrench = _ZERO6
        x_d = self._target()
        r = self.ctrl.step(q, dq, tau_ext, wrench, x_d, weights, f_d, fresh=fresh, f_env_in_sensor=True)
        tau = self.contract.command(r.tau - self.ctrl.model.gravity())
        if step % self.fcfg.joints_decimation == 0:
            channel.put(KIND_JOINTS, step, np.concatenate((q, dq, tau_ext, tau)))
        if step % self.decimation == 0:
            self._put_step(step, r, q, x_d)
        self._success_rate(state.control_command_success_rate)
        return tau

    def _put_step(self, step: int, r, q, x_d) -> None:
        import pinocchio as pin

        fields = {name: getattr(r, name) for name, _ in STEP_LAYOUT[:-3]}
        fields.update(q=q, pose=pin.SE3ToXYZQUAT(self.ctrl.model.oMf),
                      x_d=_NO_TARGET if x_d is None else np.concatenate(x_d))
        self.channel.put(KIND_STEP, step, pack(STEP_LAYOUT, fields))

    def _success_rate(self, rate: float) -> None:
        channel = self.channel
        channel.set_figure("success_rate", rate)
        epoch = channel.figure("min_epoch")
        if epoch != self._min_epoch:  # the bus side took the minimum: a new one starts
            self._min_epoch = epoch
            channel.set_figure("success_rate_min", 1.0)
        if self._cycle_in_motion > self.fcfg.warmup_cycles and rate < channel.figure("success_rate_min"):
            channel.set_figure("success_rate_min", rate)

    def _set_state(self, state: str) -> None:
        self.channel.set_figure("state", STATES.index(state))

    def _stopping(self) -> bool:
        return self.channel.flag("stop") > 0.0

    def _warm_up(self, cycles: int = 200) -> None:
        """Run the controller's step on the arm's current state before the motion starts: its first
        calls (lazy imports, the QPs' first factorizations, cold caches) take tens of milliseconds,
        which inside the motion would be lost cycles."""
        state = self.robot.read_once()
        q, dq = np.array(state.q), np.zeros(7)
        for _ in range(cycles):
            self.ctrl.step(q, dq, np.zeros(7), _ZERO6, None, self._weights, self._f_d)

    def _motion(self) -> None:
        """One torque-control motion until the stop flag or a fault (raised)."""
        f, channel = self.franka, self.channel
        self._warm_up()
        gc.collect()
        gc.freeze()  # what exists now is never scanned again: a full collection in the loop stays short
        self.ctrl.reset()
        self.contract.reset()
        self._x_d = None  # hold the current pose until the job sends a target from there
        self._target_floor = self._target_seq = channel.target[0]
        control = self.robot.start_torque_control()
        self._set_state("running")
        self._cycle_in_motion = 0
        ring, figures = channel.compute, channel.figures
        cycles_at = channel._fig["cycles"]
        try:
            while not self._stopping():
                state, _ = control.readOnce()
                t0 = time.perf_counter()
                tau = self.cycle(state)
                command = f.Torques(tau.tolist())
                cycles = int(figures[cycles_at])
                ring[cycles % len(ring)] = time.perf_counter() - t0
                control.writeOnce(command)
                figures[cycles_at] = cycles + 1
                channel.set_figure("contract_limited", self.contract.limited)
                self.step += 1
                self._cycle_in_motion += 1
        except ContractViolation:
            self._stop_cleanly(control)
            raise
        self._stop_cleanly(control)

    def _stop_cleanly(self, control) -> None:
        """Bring the command to zero within the rate limit, then finish the motion."""
        f = self.franka
        try:
            for _ in range(1000):
                control.readOnce()
                tau, done = self.contract.stopping()
                command = f.Torques(tau.tolist())
                command.motion_finished = done
                control.writeOnce(command)
                if done:
                    return
        except Exception as exc:  # the motion ended by itself (a reflex during the stop)
            log.warning("franka: the stop ended early: %s", exc)

    # -- the whole life --------------------------------------------------------------------------
    def run(self) -> None:
        raise_priority(self.fcfg.loop_priority)
        channel = self.channel
        while not self._stopping():
            try:
                if self.robot is None:
                    self.connect()
                self._motion()
            except Exception as exc:  # a libfranka fault or the contract: report, wait, recover
                if self._stopping():
                    break
                channel.set_figure("faults", channel.figure("faults") + 1)
                self._set_state("fault")
                kind = fault_kind(exc)
                log.error("franka: fault (%s) at cycle %d: %s", kind, self.step, exc)
                self.events(("fault", self.step, kind, str(exc), self._errors(), False))
                if kind == "connection":
                    self.robot = None
                if not self._await_recovery():
                    break
                self._recover()
        self._set_state("stopped")

    def _errors(self) -> list[str]:
        """libfranka's active error flags, by name (empty if the arm cannot be read)."""
        try:
            errors = self.robot.read_once().last_motion_errors
        except Exception:
            return []
        names = [n for n in dir(errors) if not n.startswith("_")]
        return [n for n in names if getattr(errors, n, False) is True]

    def _await_recovery(self) -> bool:
        fc = self.fcfg
        if fc.auto_recover and self._auto_recoveries < fc.auto_recover_max:
            self._auto_recoveries += 1
            time.sleep(fc.recover_settle_s)
            return not self._stopping()
        log.info("franka: waiting for `a3cqp recover`")
        while not self._stopping():
            requested = self.channel.flag("recover")
            if requested != self._recover_seen:
                self._recover_seen = requested
                self._auto_recoveries = 0
                return True
            time.sleep(0.02)  # a person's command: 20 ms is immediate
        return False

    def _recover(self) -> None:
        channel = self.channel
        self._set_state("recovering")
        try:
            if self.robot is None:
                self.connect()
            self.robot.automatic_error_recovery()
        except Exception as exc:
            log.error("franka: recovery failed: %s", exc)
            self.robot = None
            time.sleep(self.fcfg.recover_settle_s)
            return
        channel.set_figure("recoveries", channel.figure("recoveries") + 1)
        log.info("franka: recovered; torque control restarts holding the current pose")
        self.events(("fault", self.step, "", "recovered", [], True))
