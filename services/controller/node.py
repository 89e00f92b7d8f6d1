"""``a3cqp controller``: the QP controller as a process on the bus.

For each step ``k`` it needs ``state/joints`` and ``state/ft`` of ``k``; every 10th step it publishes
``agent/obs`` and, in ``lockstep``, applies the agents' answers to observation ``k`` from step
``k + 10`` on, waiting for them (up to ``clock.lockstep_timeout_s``) when an agent that is alive has
not answered yet.  In ``realtime`` it uses whatever answers have arrived.  Answers older than
``clock.agent_stale_steps`` are stale: the controller blends in the safe weights.  It then publishes
``cmd/torque`` for ``k`` and, with each observation, ``controller/status`` (messages.py): at 1 kHz only
the loop's own traffic.

Bad input is refused and counted: an answer to no observation it sent; an agent output
off the simplex, with ``f_d`` beyond ``controller.fd_max`` or on another axis's key, and a job target
farther than ``controller.target_max_distance`` from the tool (these still answer their observation:
lockstep does not wait, the value is not used); a state older than the last one computed, unless
``clock.STALE_RESYNC`` of them in a row show the sim's steps went back (then it starts afresh).

The step is computed in the bus callback that completes its inputs (no thread hop on the 1 kHz
path); a watchdog thread only resolves a lockstep wait on agents that time out.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from a3cqp.v1 import agent_pb2, job_pb2, state_pb2
from services.common.bus import Bus
from services.common.clock import STALE_RESYNC
from services.common.codec import Rejected
from services.common.config import load_config
from services.common.keys import AXES
from services.common.lifecycle import stop_on_signals
from services.controller.answers import DelayedAnswers
from services.controller.inputs import agent_output_problem, target_problem
from services.controller.messages import ContactPeaks, observation_message, status_message, torque_message

log = logging.getLogger("a3cqp.controller")
AGENTS = tuple(f"agent-{axis}" for axis in AXES)
JOB = "job"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--clock", choices=("lockstep", "realtime"), help="default: clock.mode")
    parser.add_argument("--robot", choices=("sim", "franka"),
                        help="sim: the simulator over the bus; franka: an FR3 through libfranka, the 1 kHz "
                             "loop in this process (default: robot.kind)")
    parser.add_argument("--robot-ip", help="the FR3's FCI address (default: franka.address)")


class ControllerNode:
    def __init__(self, cfg, bus: Bus, mode: str):
        from services.controller.controller import make_controller
        self.cfg, self.bus, self.mode = cfg, bus, mode
        self.ctrl = make_controller(cfg)
        self.decimation = cfg.clock.agent_decimation
        self.lock = threading.RLock()
        self.joints: state_pb2.JointState | None = None
        self.ft: dict[int, np.ndarray] = {}
        self.last_step = -1
        self.last_cmd = None
        self.episode = None
        self.waiting_since: float | None = None
        self.answers = DelayedAnswers(AGENTS + (JOB,), self.decimation)
        self.alive: set[str] = set()
        self._weights_key = None
        self.weights = np.tile([1.0, 0.0, 0.0], (6, 1))
        self.f_d = np.zeros(6)
        self.x_d = None
        self.phase = ""
        self.stale_states = 0
        self.fd_max = np.asarray(cfg.controller.fd_max, dtype=float)
        self.peaks = ContactPeaks(self.decimation)
        keys = bus.keys
        self.pub_torque = bus.publisher(keys.cmd_torque)
        self.pub_status = bus.publisher(keys.controller_status)
        self.pub_obs = bus.publisher(keys.agent_obs)
        bus.subscribe(keys.ft, state_pb2.FtWrench, self._on_ft)
        bus.subscribe(keys.joints, state_pb2.JointState, self._on_joints)
        bus.subscribe(keys.job_target, job_pb2.JobTarget, self._on_target, check=self._check_answer)
        for axis in AXES:
            bus.subscribe(keys.agent_out(axis), agent_pb2.AgentOutput, self._on_agent,
                          check=self._check_answer)
        bus.watch_alive(self._on_alive)

    # -- inputs ------------------------------------------------------------------------------
    def _on_alive(self, name: str, up: bool) -> None:
        with self.lock:
            (self.alive.add if up else self.alive.discard)(name)
        if not up:
            self._try_step()

    def _check_answer(self, msg) -> None:
        """An answer (job target, agent output) must answer an observation this controller sent:
        not an older one (stale, or of another episode) nor one still to come."""
        if msg.stamp.step not in self.answers.sent:
            raise Rejected(f"answers step {msg.stamp.step}, not an observation of the last "
                           f"{self.answers.keep} sent")

    # A refused answer is kept as None: the observation counts as answered (lockstep does not wait
    # for it), its value is not used (no new target; that agent's weights are not fresh).
    def _on_target(self, msg, key) -> None:
        target = ((np.array(msg.pose.position), np.array(msg.pose.quaternion)), msg.phase)
        with self.lock:
            tcp = self.ctrl.model.p if self.last_step >= 0 else None
            problem = target_problem(target[0][0], tcp, self.cfg.controller.target_max_distance)
            if problem:
                self.bus.reject(key, problem)
                target = None
            self.answers.put(JOB, msg.stamp.step, target)
        self._try_step()

    def _on_agent(self, msg, key) -> None:
        axis = key.split("/")[-2]
        problem = agent_output_problem(msg, axis, self.fd_max)
        if problem:
            self.bus.reject(key, problem)
        with self.lock:
            self.answers.put(f"agent-{axis}", msg.stamp.step,
                             None if problem else (msg.w1, msg.w2, msg.w3, msg.f_d))
        self._try_step()

    def _on_ft(self, msg, _key) -> None:
        with self.lock:
            self.ft[msg.stamp.step] = np.array(msg.wrench[:])  # [:]: a list, ~5x faster to convert
            if len(self.ft) > 64:  # keep the readings nearest the step in work (not bogus far ones)
                for step in sorted(self.ft, key=lambda s: abs(s - self.last_step))[32:]:
                    del self.ft[step]
        self._try_step()

    def _on_joints(self, msg, key) -> None:
        with self.lock:
            step = msg.stamp.step
            if step <= self.last_step and msg.episode == self.episode:
                # A republished state: our answer was lost (e.g. before the routes existed). The
                # step is not computed twice (q* would be integrated twice): the answer is resent.
                if step == self.last_step:
                    if self.last_cmd is not None:
                        self.pub_torque.put(self.last_cmd)
                    return
                self.stale_states += 1
                if self.stale_states < STALE_RESYNC:
                    self.bus.reject(key, f"state of step {step} is older than step {self.last_step}")
                    return
                # The sim's steps went back for good (restarted; or a bogus far-future state got
                # in): follow them afresh, as in a new episode.
                log.warning("controller: state/joints went back from step %d to %d: resynchronized",
                            self.last_step, step)
                self.bus.counters.add("resyncs")
                self.episode, self.last_step = None, -1
            self.stale_states = 0
            self.joints = msg
        self._try_step()

    # -- the step ----------------------------------------------------------------------------
    def _answers_ready(self, step: int) -> bool:
        """Lockstep: have the agents and the job alive at observation ``step - 10`` answered it?"""
        if self.mode != "lockstep":
            return True
        pending = self.answers.missing(step, self.alive)
        if not pending:
            return True
        if self.waiting_since is None:
            self.waiting_since = time.monotonic()
        if time.monotonic() - self.waiting_since > self.cfg.clock.lockstep_timeout_s:
            self.bus.counters.add("answer_timeouts")
            self.bus.reject(self.bus.keys.agent_obs, f"{pending} did not answer observation "
                            f"{step - self.decimation} in time: going on without them")
            return True
        return False

    def _inputs_at(self, step: int) -> bool:
        """Set weights, f_d and x_d answering observations up to ``step - 10``; True if fresh."""
        answers = [self.answers.at(agent, step) for agent in AGENTS]  # (answered step, value)
        answers = [(None, None) if value is None else (at, value) for at, value in answers]  # refused
        key = tuple(at for at, _ in answers)
        if key != self._weights_key and None not in key:
            self._weights_key = key
            values = np.array([value for _, value in answers])
            self.weights, self.f_d = values[:, :3].copy(), values[:, 3].copy()
        _, target = self.answers.at(JOB, step)
        if target is not None:
            self.x_d, self.phase = target
        if None in key:
            return False
        return step - min(key) <= self.cfg.clock.agent_stale_steps + self.decimation

    def _try_step(self) -> None:
        with self.lock:
            js = self.joints
            if js is None:
                return
            step = js.stamp.step
            if (step <= self.last_step and js.episode == self.episode) or step not in self.ft:
                return
            if not self._answers_ready(step):
                return
            self.waiting_since = None
            self._compute(js, self.ft[step])

    def _compute(self, js: state_pb2.JointState, wrench_sensor: np.ndarray) -> None:
        t0 = time.perf_counter()
        step = js.stamp.step
        if js.episode != self.episode:
            self.ctrl.reset()
            self.answers.reset()
            self._weights_key, self.x_d = None, None
            self.peaks.reset()
            self.episode = js.episode
        self.last_step = step
        q, dq, tau_ext = np.array(js.q[:]), np.array(js.dq[:]), np.array(js.tau_ext[:])
        fresh = self._inputs_at(step)
        result = self.ctrl.step(q, dq, tau_ext, wrench_sensor, self.x_d, self.weights, self.f_d,
                                fresh=fresh, f_env_in_sensor=True)
        model = self.ctrl.model
        if result.speed_limited:  # the tool-speed bound held the robot back (an operator pushing hard)
            self.bus.counters.add("speed_limited")
        cmd = torque_message(step, js.stamp.sim_time, result)
        self.pub_torque.put(cmd)
        self.last_cmd = cmd
        self.peaks.add(result.f_env_L)
        if step % self.decimation == 0:
            self._publish_obs(step, js.stamp.sim_time, result)
            self._publish_status(step, js.stamp.sim_time, result, model)
        self.bus.set_step(step, js.stamp.sim_time)
        self.bus.loop.record(time.perf_counter() - t0)
        self.ft.pop(step, None)

    def _publish_obs(self, step: int, sim_time: float, r) -> None:
        obs = observation_message(step, sim_time, r, self.cfg.controller, self.episode)
        self.answers.observation_sent(step, self.alive)
        self.pub_obs.put(obs)

    def _publish_status(self, step: int, sim_time: float, r, model) -> None:
        self.pub_status.put(status_message(step, sim_time, r, model, self.phase, self.episode, self.x_d,
                                           self.peaks.take()))

    def watchdog(self, stop: threading.Event) -> None:
        """Resolve a lockstep wait on agents that never answer (they died mid-observation)."""
        period = min(0.05, self.cfg.clock.lockstep_timeout_s / 4)
        while not stop.wait(period):
            if self.waiting_since is not None:
                self._try_step()


def prepare(args) -> None:
    """A standby's head start: the model's and the QPs' libraries (Pinocchio, PIQP)."""
    import services.controller.controller  # noqa: F401
    if (args.robot or load_config(args.config).robot.kind) == "franka":
        import services.controller.franka.node  # noqa: F401


def main(args) -> int:
    overrides = {"franka": {"address": args.robot_ip}} if args.robot_ip else None
    cfg = load_config(args.config, overrides)
    stop = stop_on_signals()
    if (args.robot or cfg.robot.kind) == "franka":
        from services.controller.franka.node import run

        return run(cfg, stop)
    mode = args.clock or cfg.clock.mode
    with Bus("controller", cfg, announce=False) as bus:
        node = ControllerNode(cfg, bus, mode)
        bus.announce()
        log.info("controller: %s clock, waiting for state/joints", mode)
        node.watchdog(stop)
    return 0
