"""``a3cqp dashboard``: a Viser server that shows the bus and steers the system.

Zenoh callbacks only store into :class:`~services.dashboard.state.LiveState`; one render thread
samples it at ``dashboard.render_hz`` (``controller/status``, joints included, is decoded and
validated there, at that rate) and updates the Viser scene and GUI.  GUI callbacks (Viser's thread
pool) publish on the bus: ``job/control``, ``sim/control``, ``operator/wrench``, ``robot/control``
(Recover, on a real arm's fault); record and replay run as child processes.  ``--robot franka``
shows the FR3 (:mod:`services.dashboard.fr3_view`) and its robot panel, without the sim's controls.
Viser serves its web client itself: no internet needed.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from pathlib import Path

import numpy as np

from a3cqp.v1 import control_pb2, health_pb2, job_pb2, robot_pb2, state_pb2
from services.common import codec
from services.common.bus import Bus
from services.common.config import load_config
from services.common.identity import identity_from_env
from services.common.lifecycle import stop_on_signals
from services.dashboard.login import Login
from services.dashboard.panels import Panels
from services.dashboard.scene3d import Scene3D
from services.dashboard.state import History, LiveState
from services.dashboard.subproc import ChildCommand

log = logging.getLogger("a3cqp.dashboard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8080, help="HTTP port of the web page")
    parser.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: the LAN)")
    parser.add_argument("--robot", choices=("sim", "franka"),
                        help="the arm shown: sim (the simulated Panda, with the sim's scene reset and "
                             "operator push) or franka (the FR3, with the robot panel; franky-sim's "
                             "meshes when it is installed) (default: robot.kind)")


def _stamp(msg, step: int, sim_time: float) -> None:
    msg.stamp.step, msg.stamp.sim_time, msg.stamp.wall_time = step, sim_time, time.time()


class Dashboard:
    def __init__(self, cfg, bus: Bus, server, config_path: str | None = None,
                 login: Login | None = None, robot: str | None = None):
        self.cfg, self.bus, self.server = cfg, bus, server
        self.robot = robot or cfg.robot.kind  # "sim" or "franka"
        self.login = login or Login(None)
        self.dcfg = cfg.dashboard
        self.config_path = config_path
        self.state = LiveState()
        self.history = History(self.dcfg.history)
        self.scene3d = Scene3D(server, cfg, self.dcfg, robot=self.robot)
        self.panels = Panels(server, self.dcfg, self, robot=self.robot)
        self.recorder = ChildCommand("recorder")
        self.replayer = ChildCommand("replay")
        self.last_status = None
        self.step, self.sim_time = 0, 0.0
        self._replot = threading.Event()
        self._seen = {"status": 0, "scene": 0, "robot": 0}
        self._handle = None
        self._drag_anchor = None
        self._last_drag_put = 0.0
        keys = bus.keys
        self.pub_wrench = bus.publisher(keys.operator_wrench)
        self.pub_sim = bus.publisher(keys.sim_control)
        self.pub_job = bus.publisher(keys.job_control)
        self.pub_robot = bus.publisher(keys.robot_control)
        bus.subscribe_raw(keys.controller_status, self.state.on_status_raw)
        bus.subscribe(keys.scene, state_pb2.ScenePoses, self.state.on_scene)
        bus.subscribe(keys.health("*"), health_pb2.Health, self.state.on_health)
        bus.subscribe(keys.job_event, job_pb2.JobEvent, self.state.on_event)
        bus.subscribe(keys.robot_status, robot_pb2.RobotStatus, self.state.on_robot_status)
        bus.subscribe(keys.robot_fault, robot_pb2.RobotFault, self.state.on_robot_fault)
        bus.watch_alive(self.state.on_alive)
        self._wire_controls()

    # -- controls (Viser thread pool) -------------------------------------------------------------
    def _wire_controls(self) -> None:
        """Every control acts only for a client that may use it (:class:`Login`)."""
        p = self.panels
        self.login.attach(self.server)
        controls = (
            (p.btn_start.on_click, lambda _e: self.job_command(job_pb2.JobControl.START)),
            (p.btn_stop.on_click, lambda _e: self.job_command(job_pb2.JobControl.STOP)),
            (p.btn_reset_job.on_click, lambda _e: self.job_command(job_pb2.JobControl.RESET)),
            (p.btn_reset_sim.on_click, lambda _e: self.reset_sim(p.scene.value, int(p.seed.value))),
            (p.btn_push.on_click,
             lambda _e: self.push((p.fx.value, p.fy.value, p.fz.value), p.duration.value)),
            (p.btn_release.on_click, lambda _e: self.push((0.0, 0.0, 0.0), 0.0)),
            (p.handle_on.on_update, lambda _e: self._toggle_handle(p.handle_on.value)),
            (p.btn_rec.on_click, lambda _e: self.start_recording(p.rec_file.value)),
            (p.btn_rec_stop.on_click, lambda _e: p.say(self.recorder.stop())),
            (p.btn_replay.on_click, lambda _e: self.start_replay(p.rec_file.value)),
            (p.btn_replay_stop.on_click, lambda _e: p.say(self.replayer.stop())),
            (p.btn_recover.on_click, lambda _e: self.recover()),
        )
        for register, action in controls:
            register(self.login.guard(action, self._refused))

    def _refused(self) -> None:
        self.panels.say("🔒 controls locked: log in with the access token (Login panel) first; "
                        "nothing was sent.")

    def _refuse_unless(self, service: str, what: str) -> bool:
        if service == "sim" and self.robot != "sim":
            self.panels.say(f"⚠ {what}: the FR3 (--robot franka) has no simulator on the bus: not sent.")
            return True
        if self.state.is_alive(service):
            return False
        self.panels.say(f"⚠ {what}: `{service}` is not running, nothing would act: not sent.")
        return True

    def job_command(self, command: int) -> None:
        name = job_pb2.JobControl.Command.Name(command).lower()
        if self._refuse_unless("job", f"job {name}"):
            return
        msg = job_pb2.JobControl(command=command, job=self.panels.job_name.value)
        _stamp(msg, self.step, self.sim_time)
        self.pub_job.put(msg)
        self.panels.say(f"job {name} sent ({msg.job})")

    def recover(self) -> None:
        """Ask the real arm's controller to recover from its fault (``a3cqp recover``'s message)."""
        if self._refuse_unless("controller", "recover"):
            self.panels.recover_note.content = "⚠ `controller` is not running: recover not sent."
            return
        self.pub_robot.put(robot_pb2.RobotControl(command="recover"))
        text = (f"recover sent at {time.strftime('%H:%M:%S')}: waiting for the arm "
                "(the notice goes once it runs again)")
        self.panels.recover_note.content = text
        self.panels.say(text)

    def reset_sim(self, scene: str, seed: int) -> None:
        if self._refuse_unless("sim", "sim reset"):
            return
        msg = control_pb2.SimControl(command=control_pb2.SimControl.RESET, scene=scene, seed=seed)
        _stamp(msg, self.step, self.sim_time)
        self.pub_sim.put(msg)
        self.panels.say(f"sim reset sent: scene {scene}, seed {seed}")

    def push(self, force, duration_s: float, source: str = "dashboard", quiet: bool = False) -> bool:
        if self._refuse_unless("sim", "operator push"):
            return False
        msg = control_pb2.OperatorWrench(wrench=[float(f) for f in force] + [0.0, 0.0, 0.0],
                                         source=source, duration_s=float(duration_s))
        _stamp(msg, self.step, self.sim_time)
        self.pub_wrench.put(msg)
        if not quiet:
            self.panels.say(f"push sent: F = {np.round(force, 1).tolist()} N for "
                            f"{duration_s:.2f} s" if any(force) else "zero wrench sent (released)")
        return True

    def _toggle_handle(self, on: bool) -> None:
        if not on:
            if self._handle is not None:
                self._handle.remove()
                self._handle = None
            return
        if self._handle is not None:
            return
        self._handle = self.server.scene.add_transform_controls(
            "/operator_handle", scale=0.15, disable_rotations=True, position=self._tcp_position())

        @self._handle.on_update
        def _(event) -> None:
            if not self.login.allowed(event.client_id):
                self._refused()
                return
            pos = np.asarray(event.target.position, dtype=float)
            if event.phase == "start":
                self._drag_anchor = pos
            elif event.phase == "end":
                self._drag_anchor = None
                self.push((0.0, 0.0, 0.0), 0.0, source="dashboard-handle")
            elif self._drag_anchor is not None and time.monotonic() - self._last_drag_put > 0.04:
                self._last_drag_put = time.monotonic()
                f = self.dcfg.handle_stiffness * (pos - self._drag_anchor)
                norm = np.linalg.norm(f)
                if norm > self.dcfg.push_max:
                    f *= self.dcfg.push_max / norm
                self.push(f, self.dcfg.handle_hold_s, source="dashboard-handle", quiet=True)
                self.panels.say(f"handle: F = {np.round(f, 1).tolist()} N")

    def _tcp_position(self) -> tuple:
        s = self.last_status
        return tuple(s.pose.position) if s is not None and len(s.pose.position) == 3 else (0.3, 0.0, 0.45)

    def _child_args(self, args: list[str]) -> list[str]:
        return (["--config", self.config_path] if self.config_path else []) + args

    def start_recording(self, path: str) -> None:
        if not path:
            d = Path(self.dcfg.recordings_dir)
            d.mkdir(parents=True, exist_ok=True)
            path = str(d / time.strftime("a3cqp-%Y%m%d-%H%M%S.mcap"))
            self.panels.rec_file.value = path
        self.panels.say(self.recorder.start(self._child_args(["record", path])))

    def start_replay(self, path: str) -> None:
        if not path or not Path(path).is_file():
            self.panels.say(f"⚠ replay: no such file {path!r}")
            return
        self.panels.say(self.replayer.start(self._child_args(["replay", path])))

    def replot(self) -> None:
        self._replot.set()

    # -- render thread --------------------------------------------------------------------------
    def _decode(self, cls, data: bytes, key: str):
        try:
            return codec.decode(cls, data)
        except codec.Rejected as exc:
            self.bus.reject(key, str(exc))
            return None

    def tick(self) -> None:
        st = self.state
        with st.lock:
            sseq, sraw = st.status_seq, st.status_raw
            cseq, scene = st.scene_seq, st.scene
        if sseq != self._seen["status"] and sraw is not None:
            self._seen["status"] = sseq
            msg = self._decode(control_pb2.ControllerStatus, sraw, self.bus.keys.controller_status)
            if msg is not None:
                self.step, self.sim_time = msg.stamp.step, msg.stamp.sim_time
                st.note_sim_time(msg.stamp.sim_time)
                self.scene3d.set_joints(msg.q)  # the joints the controller measured at that step
                self.last_status = msg
                self.history.append_status(msg)
                self.scene3d.set_status(msg)
                if self._handle is not None and self._drag_anchor is None:
                    self._handle.position = self._tcp_position()
        if cseq != self._seen["scene"] and scene is not None:
            self._seen["scene"] = cseq
            self.scene3d.set_scene(scene)
        if st.robot_seq != self._seen["robot"]:  # a fault shows at once, not at the next slow tick
            self._seen["robot"] = st.robot_seq
            self.panels.update_robot(*st.robot())

    def slow_tick(self) -> None:
        st = self.state
        with st.lock:
            services = dict(st.services)
            events = list(st.events)
        self.panels.update_health(services, self.last_status, st.realtime_factor(), events)
        self.panels.update_availability(st.is_alive)
        self.panels.update_robot(*st.robot())  # the status's age too
        text = f"{self.recorder.describe()}\n\n{self.replayer.describe()}"
        if self.panels.rec_status.content != text:
            self.panels.rec_status.content = text
        up = sum(1 for s in services.values() if s.alive)
        banner = (f"**a3cqp dashboard** · robot `{self.bus.keys.robot}` · {up} services up · "
                  f"step {self.step} · t = {self.sim_time:.2f} s"
                  + (f" · ⚠ {self.scene3d.robot_error}" if self.scene3d.robot_error else ""))
        self.panels.banner.content = banner

    def run(self, stop: threading.Event) -> None:
        period = 1.0 / self.dcfg.render_hz
        plot_period, slow_period = 1.0 / self.dcfg.plot_hz, 1.0
        next_plot = next_slow = 0.0
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                self.tick()
                if t0 >= next_plot or self._replot.is_set():
                    self._replot.clear()
                    next_plot = t0 + plot_period
                    self.panels.update_plots(self.history.window(self.dcfg.window_s))
                if t0 >= next_slow:
                    next_slow = t0 + slow_period
                    self.slow_tick()
            except Exception:  # noqa: BLE001 - the view must survive any bad sample or race
                log.exception("dashboard: render tick failed")
            self.bus.loop.record(time.monotonic() - t0)
            stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def close(self) -> None:
        for child in (self.recorder, self.replayer):
            if child.running():
                child.stop()


def prepare(args) -> None:
    """A standby's head start: the web server's and the 3D robot's libraries."""
    import viser  # noqa: F401
    try:
        import yourdfpy  # noqa: F401
        from viser.extras import ViserUrdf  # noqa: F401
    except ImportError:  # said in the log and the GUI when the robot loads
        pass


def main(args) -> int:
    import viser

    cfg = load_config(args.config)
    login, fresh_token = Login.for_host(args.host, cfg.dashboard.login, identity_from_env())
    stop = stop_on_signals()
    with Bus("dashboard", cfg, announce=False) as bus:
        server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
        try:
            dash = Dashboard(cfg, bus, server, config_path=args.config, login=login,
                             robot=getattr(args, "robot", None))
            bus.announce()
            print(f"dashboard: serving on http://{args.host}:{server.get_port()}"
                  + ("; controls need the access token" if login.required else ""), flush=True)
            if fresh_token is not None:
                print(f"dashboard: access token (this run only): {fresh_token}", flush=True)
            dash.run(stop)
            dash.close()
        finally:
            server.stop()
    return 0
