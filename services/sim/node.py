"""``a3cqp sim``: the simulator as a process on the bus.

Each step ``k``: publish ``state/ft`` then ``state/joints`` for ``k``; take the torque answering ``k``
(``lockstep``: wait for it; ``realtime``: whatever arrived by the next wall-clock tick, the previous
one held up to ``clock.hold_steps``); step the physics.  With no valid command the robot is braked
(gravity compensation + joint damping), counted and logged; in lockstep that is after
``clock.lockstep_timeout_s``, or at once when the controller's liveliness token goes (a controller
that comes back gets the state again right away).  All PyBullet calls stay on the main
thread: the bus callbacks only hand commands over.  The step ``k`` counts on across resets; each
reset increments the ``episode`` that every state message carries.  The loop time in its health
(``loop_p50_us``) is a step's own work: physics, sensing and publication, not the wait for the torque.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from a3cqp.v1 import control_pb2, state_pb2
from services.common.bus import Bus
from services.common.clock import RealtimePacer
from services.common.codec import Rejected
from services.common.config import load_config
from services.common.lifecycle import stop_on_signals
from services.sim.scenes import SCENES

log = logging.getLogger("a3cqp.sim")
# How long a starting sim waits for the routes of subscribers already on the bus (a recorder, a
# controller) before its first state: milliseconds on a LAN; nobody there yet (the launcher starts
# the sim first) costs this much once.
FIRST_STATE_WAIT_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene", default="peg_in_hole", choices=("peg_in_hole", "polishing", "empty"))
    parser.add_argument("--seed", type=int, default=0, help="seed of the scene's perturbations")
    parser.add_argument("--clock", choices=("lockstep", "realtime"), help="default: clock.mode")
    parser.add_argument("--max-steps", type=int, default=0, help="stop after N steps (0: run until stopped)")


def _pose(msg, pos, quat) -> None:
    msg.position.extend(float(v) for v in pos)
    msg.quaternion.extend(float(v) for v in quat)


class SimNode:
    def __init__(self, cfg, bus: Bus, world, scene: str, seed: int, mode: str):
        self.cfg, self.bus, self.world, self.mode = cfg, bus, world, mode
        self.dt = cfg.clock.dt
        self.step = 0
        self.episode = 0
        self.scene, self.seed = scene, seed
        self.paused = False
        self.commanded_once = False
        self._cmd = threading.Condition()
        self._tau: np.ndarray | None = None
        self._tau_step = -1
        self._inbox: list = []           # operator wrenches and sim controls, for the main thread
        self._controller_change: bool | None = None  # the controller's token came (True) or went (False)
        keys = bus.keys
        self.pub_joints = bus.publisher(keys.joints)
        self.pub_ft = bus.publisher(keys.ft)
        self.pub_scene = bus.publisher(keys.scene)
        self.pub_truth: dict[str, object] = {}
        bus.subscribe(keys.cmd_torque, control_pb2.TorqueCommand, self._on_torque, check=self._check_torque)
        bus.subscribe(keys.operator_wrench, control_pb2.OperatorWrench, self._on_inbox,
                      check=self._check_wrench)
        bus.subscribe(keys.sim_control, control_pb2.SimControl, self._on_inbox, check=self._check_control)
        bus.watch_alive(self._on_controller_alive, service="controller")

    # -- bus callbacks (Zenoh threads): hand over only ------------------------------------
    def _check_torque(self, msg) -> None:
        step = msg.stamp.step
        if self.mode == "lockstep" and step != self.step:
            raise Rejected(f"torque for step {step} while at step {self.step}")
        if self.mode == "realtime" and not (self.step - self.cfg.clock.hold_steps <= step <= self.step):
            raise Rejected(f"torque for step {step} outside [{self.step - self.cfg.clock.hold_steps}, "
                           f"{self.step}]")

    def _check_wrench(self, msg) -> None:
        sc = self.cfg.sim
        force, moment = np.linalg.norm(msg.wrench[:3]), np.linalg.norm(msg.wrench[3:])
        if force > sc.operator_max_force or moment > sc.operator_max_torque:
            raise Rejected(f"operator wrench of {force:.0f} N, {moment:.1f} N m exceeds "
                           f"{sc.operator_max_force:.0f} N, {sc.operator_max_torque:.1f} N m")

    def _check_control(self, msg) -> None:
        sc = self.cfg.sim
        if msg.command not in (control_pb2.SimControl.RESET, control_pb2.SimControl.PAUSE,
                               control_pb2.SimControl.RESUME):
            raise Rejected(f"unknown sim/control command {msg.command}")
        if msg.scene and msg.scene not in SCENES:
            raise Rejected(f"unknown scene {msg.scene!r}; known: {list(SCENES)}")
        offset = np.abs(np.asarray(msg.hole_offset))
        if len(offset) and (offset[:3].max() > sc.reset_max_offset
                            or offset[3:].max() > np.radians(sc.reset_max_tilt_deg)):
            raise Rejected(f"hole_offset {list(msg.hole_offset)} beyond {sc.reset_max_offset} m / "
                           f"{sc.reset_max_tilt_deg} deg")

    def _on_torque(self, msg, _key) -> None:
        with self._cmd:
            if msg.stamp.step >= self._tau_step:
                self._tau = np.fromiter(msg.tau, float, 7)
                self._tau_step = msg.stamp.step
                self._cmd.notify_all()

    def _on_inbox(self, msg, _key) -> None:
        with self._cmd:
            self._inbox.append(msg)
            self._cmd.notify_all()

    def _on_controller_alive(self, _name: str, up: bool) -> None:
        """Lockstep: a controller that dies is braked for at once (not after the timeout); one that
        (re)joins gets the current state right away."""
        with self._cmd:
            self._controller_change = up
            self._cmd.notify_all()

    # -- main thread -----------------------------------------------------------------------
    def publish_state(self, tau_applied: np.ndarray | None, braking: bool) -> None:
        q, dq, tau_ext, wrench = self.world.readings()
        stamp_t = self.step * self.dt
        ft = state_pb2.FtWrench(wrench=wrench, frame="ft_sensor")
        ft.stamp.step, ft.stamp.sim_time, ft.stamp.wall_time = self.step, stamp_t, time.time()
        self.pub_ft.put(ft)
        js = state_pb2.JointState(q=q, dq=dq, tau_ext=tau_ext,
                                  braking=braking, episode=self.episode, scene=self.scene)
        if tau_applied is not None:
            js.tau.extend(tau_applied.tolist())
        js.stamp.step, js.stamp.sim_time, js.stamp.wall_time = self.step, stamp_t, ft.stamp.wall_time
        self.pub_joints.put(js)
        self.bus.set_step(self.step, stamp_t)
        if self.step % self.cfg.clock.scene_decimation == 0:
            self.publish_scene()
        if self.step % self.cfg.clock.truth_decimation == 0 and self.scene != "empty":
            self.publish_truth()

    def publish_scene(self) -> None:
        msg = state_pb2.ScenePoses(scene=self.scene)
        msg.stamp.step, msg.stamp.sim_time = self.step, self.step * self.dt
        shapes = self.world.scene_shapes()
        for name, pos, quat in self.world.scene_poses():
            obj = msg.objects.add(name=name, half_extents=shapes[name][1])
            _pose(obj.pose, pos, quat)
        self.pub_scene.put(msg)

    def publish_truth(self) -> None:
        truth = self.world.truth()
        msg = state_pb2.Truth(scene=self.scene, episode=self.episode)
        msg.stamp.step, msg.stamp.sim_time = self.step, self.step * self.dt
        for field in ("translation_misalignment_mm", "rotation_misalignment_deg", "insertion_depth_m",
                      "contact_force_n", "inserted", "in_contact", "joint_speed_share"):
            if field in truth:
                setattr(msg, field, truth[field])
        if "plate_contact" in truth:
            msg.in_contact = truth["plate_contact"]
            msg.contact_force_n = abs(truth["plate_force_n"])
            msg.tip_height_m = truth["tip_height_above_plate_m"]
            msg.tip_on_plate_xy.extend(truth["tip_on_plate_xy"])
        _pose(msg.tool_tip, truth["tcp_pos"], truth["tcp_quat"])
        if self.scene not in self.pub_truth:
            self.pub_truth[self.scene] = self.bus.publisher(self.bus.keys.truth(self.scene))
        self.pub_truth[self.scene].put(msg)

    def _handle_inbox(self) -> None:
        with self._cmd:
            inbox, self._inbox = self._inbox, []
        for msg in inbox:
            if isinstance(msg, control_pb2.OperatorWrench):
                steps = round(msg.duration_s / self.dt) if msg.duration_s > 0 else None
                self.world.apply_operator_wrench(np.asarray(msg.wrench), steps)
            elif msg.command == control_pb2.SimControl.RESET:
                scene = msg.scene or self.scene
                try:
                    self.world.reset(scene, msg.seed, tuple(msg.hole_offset) or None)
                except ValueError as exc:
                    self.bus.reject(self.bus.keys.sim_control, str(exc))
                    continue
                self.scene, self.seed = scene, msg.seed
                self.episode += 1
                self.commanded_once = False
                log.info("reset: scene %s, seed %d, episode %d", scene, msg.seed, self.episode)
                self.bus.counters.add("resets")
            elif msg.command in (control_pb2.SimControl.PAUSE, control_pb2.SimControl.RESUME):
                self.paused = msg.command == control_pb2.SimControl.PAUSE

    def _command_lockstep(self, stop: threading.Event) -> np.ndarray | None:
        """The torque answering this step, the brake (after the timeout, or at once when the
        controller's token goes), or None (publish the state again and wait on)."""
        timeout = self.cfg.clock.lockstep_timeout_s
        with self._cmd:
            while self._tau_step != self.step:
                got = self._controller_change is not None or self._cmd.wait(timeout)
                if stop.is_set() or self._inbox:
                    return None
                change, self._controller_change = self._controller_change, None
                if change and self._tau_step != self.step:
                    return None  # a (re)started controller: republish the state it waits for
                if change is False and self.commanded_once:
                    got = False  # the controller is gone: brake now, not after the timeout
                if not got and self._tau_step != self.step:
                    if not self.commanded_once:
                        return None  # nobody drives yet: republish and keep waiting
                    self.bus.counters.add("missing_command")
                    self.bus.reject(self.bus.keys.cmd_torque, f"no torque for step {self.step} "
                                    f"within {timeout} s or no controller: braking")
                    return self.world.brake_torque()
            self.commanded_once = True
            return self._tau

    def _command_realtime(self) -> tuple[np.ndarray, bool]:
        with self._cmd:
            tau, tau_step = self._tau, self._tau_step
        if tau_step == self.step:
            return tau, False
        self.bus.counters.add("late")
        if tau is not None and self.step - tau_step <= self.cfg.clock.hold_steps:
            return tau, False
        return self.world.brake_torque(), True

    def run(self, stop: threading.Event, max_steps: int = 0) -> None:
        pacer = RealtimePacer(self.dt) if self.mode == "realtime" else None
        tau_applied, braking = None, False
        self.publish_state(None, False)
        while not stop.is_set() and not (max_steps and self.step >= max_steps):
            if self._inbox:
                episode = self.episode
                self._handle_inbox()
                if self.episode != episode:
                    self.publish_state(None, False)
                    continue
            if self.paused:
                with self._cmd:
                    self._cmd.wait(0.1)
                continue
            if pacer is not None:
                pacer.wait()
                tau, braking = self._command_realtime()
            else:
                tau = self._command_lockstep(stop)
                if tau is None:
                    if not stop.is_set() and not self._inbox:
                        self.publish_state(tau_applied, braking)  # a late joiner sees the state
                    continue
                braking = self._tau_step != self.step
            t0 = time.perf_counter()  # health's loop time: the step's own work, not the wait for tau
            tau_applied = np.clip(tau, -self.world.tau_max, self.world.tau_max)
            self.world.step(tau_applied)
            self.step += 1
            self.publish_state(tau_applied, braking)
            self.bus.loop.record(time.perf_counter() - t0)


def main(args) -> int:
    from services.sim.world import SimWorld

    cfg = load_config(args.config)
    mode = args.clock or cfg.clock.mode
    stop = stop_on_signals()
    world = SimWorld(cfg)
    world.reset(args.scene, args.seed)
    with Bus("sim", cfg, announce=False) as bus:
        node = SimNode(cfg, bus, world, args.scene, args.seed, mode)
        node.pub_joints.wait_matched(FIRST_STATE_WAIT_S)  # the first state is not lost to everyone
        bus.announce()
        log.info("sim: scene %s, seed %d, %s clock, %.0f Hz", args.scene, args.seed, mode, 1 / cfg.clock.dt)
        node.run(stop, args.max_steps)
    world.close()
    return 0
