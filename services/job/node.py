"""``a3cqp job peg-in-hole|polishing``: the trajectory planner on the bus.

It answers the controller's status every agent period (step ``k`` with ``k % 10 == 0``) with a
``job/target`` stamped ``k`` (the controller applies it from ``k + 10``, like the agents' outputs,
so lockstep runs are repeatable), and publishes ``job/event`` on every phase change, success and
failure.  ``job/control`` starts, stops and resets it.  A new sim episode restarts the job.

On a real arm, ``robot/fault`` pauses it: from a fault (``cleared=false``) on it sends no new motion
(the target holds the tool where it is, as a STOP does; phase ``paused``) and says so on
``job/event`` (INFO ``paused``, the fault's kind and detail); once the fault is cleared (the
controller, recovered, holds the current pose until a target from there arrives) it starts its
cycle afresh from the tool's current pose (INFO ``resumed``), towards the home it had.
"""

from __future__ import annotations

import argparse
import logging
import threading

import numpy as np

from a3cqp.v1 import control_pb2, job_pb2, robot_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.lifecycle import stop_on_signals
from services.common.trajectory import quat_multiply, quat_rotate, rotation_quaternion
from services.job.peg_in_hole import PegInHoleJob
from services.job.polishing import PolishingJob

log = logging.getLogger("a3cqp.job")
JOBS = ("peg-in-hole", "polishing")
EVENT_KINDS = {"phase": job_pb2.JobEvent.PHASE, "success": job_pb2.JobEvent.SUCCESS,
               "failure": job_pb2.JobEvent.FAILURE}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("job", choices=JOBS)
    parser.add_argument("--cycles", type=int, help="cycles before the job stops (default: job.cycles)")


def nominal_fixture(name: str, cfg) -> tuple[np.ndarray, np.ndarray]:
    """The work cell's nominal fixture pose (hole mouth or plate top centre, orientation xyzw)."""
    if name == "peg-in-hole":
        peg = cfg.sim.peg
        return np.array([peg.hole_xy[0], peg.hole_xy[1], peg.mouth_height]), np.array([0.0, 0, 0, 1])
    plate = cfg.sim.polish
    return np.array([plate.plate_xy[0], plate.plate_xy[1], plate.top_height]), np.array([0.0, 0, 0, 1])


def make_job(name: str, cfg, home, fixture, tolerance: float | None = None, approach_error=None,
             rng: np.random.Generator | None = None):
    """The job's state machine for a fixture pose ``(position, quaternion xyzw)``. The peg's
    ``approach_error`` (dx, dy) [m] holds for every cycle; without one, each cycle draws its own
    from ``rng``."""
    position, quat = fixture
    if name == "peg-in-hole":
        return PegInHoleJob(cfg.job, position, home, quat_rotate(quat, (0.0, 0.0, 1.0)), tolerance,
                            (0.0, 0.0) if approach_error is None else approach_error,
                            rng if approach_error is None else None)
    return PolishingJob(cfg.job, position, home)


class JobNode:
    def __init__(self, cfg, bus: Bus, name: str):
        self.cfg, self.bus, self.name = cfg, bus, name
        self.fixture = nominal_fixture(name, cfg)
        self.tolerance = None
        self.approach_error = None  # (dx, dy, tilt_x, tilt_y) from job/control; None: drawn per cycle
        self.quat_approach = None
        self.decimation = cfg.clock.agent_decimation
        self.job = None
        self.quat = None
        self.running = True
        self.home = None  # where the job started (a restart after a robot fault keeps it, and self.quat)
        self.robot_fault = None  # the RobotFault that paused the job; None: not paused
        self.trial = 0
        self.lock = threading.Lock()
        self.pub_target = bus.publisher(bus.keys.job_target)
        self.pub_event = bus.publisher(bus.keys.job_event)
        self._episode_seen = None
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, self._on_status)
        bus.subscribe(bus.keys.job_control, job_pb2.JobControl, self._on_control)
        bus.subscribe(bus.keys.robot_fault, robot_pb2.RobotFault, self._on_robot_fault)

    def _on_robot_fault(self, msg, _key) -> None:
        with self.lock:
            step, sim_time = msg.stamp.step, msg.stamp.sim_time
            if not msg.cleared:
                self.robot_fault = msg
                errors = f" [{', '.join(msg.errors)}]" if msg.errors else ""
                self._event(job_pb2.JobEvent.INFO, "paused",
                            f"paused for the robot fault: {msg.kind or 'other'}: {msg.detail}{errors}",
                            step, 0.0, sim_time)
                return
            was = self.robot_fault
            self.robot_fault = None
            # The controller restarted holding the pose where the fault left the tool: the cycle
            # starts afresh from there (the next status), never from where the old plan was.
            self.job = None
            self._event(job_pb2.JobEvent.INFO, "resumed",
                        "robot fault cleared" + (f" ({was.kind})" if was is not None else "")
                        + ": the cycle restarts from the tool's current pose", step, 0.0, sim_time)

    def _on_control(self, msg, _key) -> None:
        with self.lock:
            if msg.command == job_pb2.JobControl.STOP:
                self.running = False
                self._event(job_pb2.JobEvent.INFO, "stopped", "stopped by job/control", 0, 0.0)
            elif msg.command in (job_pb2.JobControl.START, job_pb2.JobControl.RESET):
                self.running, self.job, self.home = True, None, None
                if msg.HasField("fixture"):
                    self.fixture = (np.array(msg.fixture.position), np.array(msg.fixture.quaternion))
                self.tolerance = msg.approach_tolerance or None
                self.approach_error = np.array(msg.approach_error) if msg.approach_error else None
                self._event(job_pb2.JobEvent.INFO, "started", "started by job/control", 0, 0.0)

    def _on_status(self, msg, _key) -> None:
        step = msg.stamp.step
        if step % self.decimation or len(msg.pose.position) != 3:
            return
        with self.lock:
            tcp = np.array(msg.pose.position)
            if msg.episode != self._episode_seen:  # a new sim episode restarts the job
                self._episode_seen, self.job, self.home = msg.episode, None, None
            error = np.zeros(4) if self.approach_error is None else self.approach_error
            if self.job is None and self.home is None:  # a start (not a restart after a robot fault)
                self.home = tcp.copy()
                # The tool keeps its start orientation, tilted like the fixture.
                self.quat = quat_multiply(self.fixture[1], np.array(msg.pose.quaternion))
                self.quat_approach = quat_multiply(rotation_quaternion((*error[2:], 0.0)), self.quat)
            if self.job is None:
                rng = np.random.default_rng([self.cfg.job.seed, msg.episode])
                self.job = make_job(self.name, self.cfg, self.home, self.fixture, self.tolerance,
                                    None if self.approach_error is None else error[:2], rng)
                self.trial += 1
            state = None
            if not self.running or self.robot_fault is not None:
                target, phase = tcp, "stopped" if not self.running else "paused"
            else:
                f_ope = float(np.linalg.norm(msg.f_ope_local[:3]))
                extra = {}
                if getattr(self.job, "senses_wrench", False):  # the sensed wrench, L -> W axes
                    f_l = np.asarray(msg.f_env_local, dtype=float).reshape(2, 3)
                    extra["f_env"] = np.concatenate([quat_rotate(msg.pose.quaternion, v) for v in f_l])
                state = self.job.update(msg.stamp.sim_time, tcp, f_ope, abs(msg.f_env_local[2]), **extra)
                for ev in state.events:
                    self._event(EVENT_KINDS[ev.kind], ev.phase, ev.reason, step, ev.duration_s,
                                msg.stamp.sim_time)
                target, phase = state.target, state.phase
            out = job_pb2.JobTarget(phase=phase, job=self.name)
            out.stamp.step, out.stamp.sim_time = step, msg.stamp.sim_time
            out.pose.position.extend(np.asarray(target, dtype=float).tolist())
            approaching = phase in ("home", "approach")
            quat = self.quat_approach if approaching else self.quat
            if state is not None:
                quat = quat_multiply(state.tilt, quat)
            elif phase == "paused":  # the tool held where it is, its orientation too
                quat = np.array(msg.pose.quaternion)
            out.pose.quaternion.extend(quat.tolist())
            self.pub_target.put(out)
        self.bus.set_step(step, msg.stamp.sim_time)

    def _event(self, kind, phase: str, reason: str, step: int, duration: float, sim_time: float = 0.0):
        ev = job_pb2.JobEvent(job=self.name, kind=kind, phase=phase, reason=reason, duration_s=duration,
                              trial=self.trial, episode=self._episode_seen or 0)
        ev.stamp.step, ev.stamp.sim_time = step, sim_time
        self.pub_event.put(ev)
        log.info("%s: %s %s %s", self.name, job_pb2.JobEvent.Kind.Name(kind).lower(), phase, reason)


def main(args) -> int:
    overrides = {"job": {"cycles": args.cycles}} if args.cycles is not None else None
    cfg = load_config(args.config, overrides)
    stop = stop_on_signals()
    with Bus("job", cfg, announce=False) as bus:
        JobNode(cfg, bus, args.job)
        bus.announce()
        log.info("job %s: waiting for controller/status", args.job)
        stop.wait()
    return 0
