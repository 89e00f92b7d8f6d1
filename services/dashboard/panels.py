"""The GUI panel: per-axis uPlot charts, the health table and the controls; on a real arm, the
robot's panel (``robot/status``) and its fault notice with the Recover button (``robot/fault``)."""

from __future__ import annotations

import numpy as np

from services.dashboard.state import AXIS_CHOICES, axis_series, fault_notice, robot_summary

# the paper's phase colours: IK blue, AC green, FC red
IK, AC, FC = "rgba(40, 90, 220, 1)", "rgba(30, 160, 60, 1)", "rgba(210, 40, 40, 1)"
IK_F, AC_F, FC_F = "rgba(40, 90, 220, 0.6)", "rgba(30, 160, 60, 0.6)", "rgba(210, 40, 40, 0.6)"
IK_S, AC_S, FC_S = "rgba(40, 90, 220, 0.3)", "rgba(30, 160, 60, 0.3)", "rgba(210, 40, 40, 0.3)"
SCENES = ("peg_in_hole", "polishing", "empty")
JOBS = ("peg-in-hole", "polishing")
WATCHED = ("sim", "controller", "job", *(f"agent-{a}" for a in ("x", "y", "z", "rx", "ry", "rz")),
           "recorder")


def _phase_series() -> list[dict]:
    """Three filled strips along the bottom (scale "phase", 0..8): which task dominates."""
    return [{"label": name, "stroke": "rgba(0,0,0,0)", "fill": fill, "width": 0, "scale": "phase",
             "points": {"show": False}} for name, fill in (("IK dom.", IK_S), ("AC dom.", AC_S),
                                                           ("FC dom.", FC_S))]


def _empty(n: int) -> tuple[np.ndarray, ...]:
    return tuple(np.zeros(2) for _ in range(n))


X_SCALE = {"x": {"time": False}, "phase": {"auto": False, "range": (0.0, 12.0)}}
W_SCALE = {**X_SCALE, "y": {"auto": False, "range": (0.0, 1.05)}}
PHASE_AXIS = {"scale": "phase", "show": False}


ROBOT_WAITING = "**robot** FR3 · waiting for `robot/status` (the controller publishes it at 10 Hz)"


class Panels:
    """``robot``: ``sim`` (the scene reset and the operator push shown) or ``franka`` (a real arm or
    franka-sim: those hidden, the robot panel shown from the start)."""

    def __init__(self, server, dcfg, actions, robot: str = "sim"):
        self.server, self.dcfg, self.actions = server, dcfg, actions
        self.sim = robot == "sim"
        gui = server.gui
        gui.configure_theme(control_width="large", dark_mode=False)
        self.banner = gui.add_markdown("**a3cqp dashboard** · waiting for the bus…")
        # A real arm only (robot/status, robot/fault): hidden on the simulator; on the FR3 the robot
        # panel shows from the start (waiting for robot/status).
        with gui.add_folder("⛔ Robot fault", visible=False) as self.fault_box:
            self.fault_text = gui.add_markdown("")
            self.btn_recover = gui.add_button("Recover", color="red",
                                              hint="robot/control {recover}: the arm's automatic error "
                                                   "recovery, then torque control holding the current pose")
            self.recover_note = gui.add_markdown("")
        self.robot_panel = gui.add_markdown("" if self.sim else ROBOT_WAITING, visible=not self.sim)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Plots"):
            self.axis = gui.add_dropdown("Local axis", AXIS_CHOICES, initial_value="z")
            common = {"aspect": 2.0, "scales": X_SCALE}
            self.plot_w = gui.add_uplot(
                _empty(7), (
                    {"label": "t [s]"},
                    {"label": "w3 FC", "stroke": FC, "fill": FC_F, "width": 1},
                    {"label": "w2 AC", "stroke": AC, "fill": AC_F, "width": 1},
                    {"label": "w1 IK", "stroke": IK, "fill": IK_F, "width": 1},
                    *_phase_series()),
                title="weights (stacked) · z", axes=({}, {}, PHASE_AXIS), aspect=2.0, scales=W_SCALE)
            self.plot_fd = gui.add_uplot(
                _empty(5), ({"label": "t [s]"}, {"label": "f_d [N]", "stroke": "black", "width": 2},
                            *_phase_series()),
                title="f_d · z", axes=({}, {}, PHASE_AXIS), **common)
            self.plot_s = gui.add_uplot(
                _empty(7), (
                    {"label": "t [s]"},
                    {"label": "e_x [m]", "stroke": "rgb(90,90,90)", "width": 2, "scale": "m"},
                    {"label": "f_env [N]", "stroke": "rgb(230,120,20)", "width": 2, "scale": "N"},
                    {"label": "f_ope [N]", "stroke": "rgb(200,40,200)", "width": 2, "scale": "N"},
                    *_phase_series()),
                title="agent state · z",
                axes=({}, {"scale": "N", "label": "N"}, {"scale": "m", "side": 1, "label": "m"}, PHASE_AXIS),
                **common)
            self.axis.on_update(lambda _e: self.actions.replot())
        with tabs.add_tab("Health"):
            self.health = gui.add_markdown("no service seen yet")
            self.events = gui.add_markdown("")
        with tabs.add_tab("Controls"):
            self.control_note = gui.add_markdown("")
            with gui.add_folder("Job"):
                self.job_name = gui.add_dropdown("Job", JOBS, initial_value=JOBS[0])
                self.btn_start = gui.add_button("Start job", color="green")
                self.btn_stop = gui.add_button("Stop job", color="red")
                self.btn_reset_job = gui.add_button("Reset job")
            # the simulator's controls: hidden on the FR3 (nothing there would act on them)
            with gui.add_folder("Scene", visible=self.sim) as self.scene_box:
                self.scene = gui.add_dropdown("Scene", SCENES, initial_value=SCENES[0])
                self.seed = gui.add_number("Seed", 0, min=0, step=1)
                self.btn_reset_sim = gui.add_button("Reset sim to scene")
            with gui.add_folder("Operator push", visible=self.sim) as self.push_box:
                m = float(dcfg.push_max)
                self.fx = gui.add_slider("Fx [N]", -m, m, 0.5, 0.0)
                self.fy = gui.add_slider("Fy [N]", -m, m, 0.5, 0.0)
                self.fz = gui.add_slider("Fz [N]", -m, m, 0.5, 0.0)
                self.duration = gui.add_slider("Duration [s]", 0.05, 5.0, 0.05, float(dcfg.push_duration_s))
                self.btn_push = gui.add_button("Push")
                self.btn_release = gui.add_button("Release (zero wrench)")
                self.handle_on = gui.add_checkbox("Drag handle at the tool", False,
                                                  hint="drag the gizmo: force = stiffness x displacement")
            with gui.add_folder("Recording"):
                self.rec_file = gui.add_text("File", "")
                self.btn_rec = gui.add_button("Start recording")
                self.btn_rec_stop = gui.add_button("Stop recording")
                self.btn_replay = gui.add_button("Replay file")
                self.btn_replay_stop = gui.add_button("Stop replay")
                self.rec_status = gui.add_markdown("recorder: idle")
            self.feedback = gui.add_markdown("")
        gui.add_markdown("Arrows at the tool tip: orange f_env, magenta f_ope, cyan f* (commanded, QP 24b). "
                         "Frames: x_d (large), tcp (small).")

    # -- refreshes (render thread) ---------------------------------------------------------------
    def update_plots(self, rows: np.ndarray) -> None:
        axis = self.axis.value
        if len(rows) < 2:
            return
        s = axis_series(rows, axis)
        phase = (s["dom_ik"], s["dom_ac"], s["dom_fc"])
        t = s["t"]
        self.plot_w.data = (t, s["all"], s["ik_ac"], s["ik"], *phase)
        self.plot_fd.data = (t, s["f_d"], *phase)
        self.plot_s.data = (t, s["e_x"], s["f_env"], s["f_ope"], *phase)
        for plot, name in ((self.plot_w, "weights (stacked)"), (self.plot_fd, "f_d"),
                           (self.plot_s, "agent state")):
            title = f"{name} · {axis}"
            if plot.title != title:
                plot.title = title

    def update_health(self, services: dict, status, rtf: float | None, events) -> None:
        rows = ["| service | alive | rate Hz | late | rejected | p99 µs |", "|---|---|---|---|---|---|"]
        expected = {n for n in WATCHED if n != "recorder" and (self.sim or n != "sim")}  # no sim on the FR3
        names = sorted(set(services) | expected,
                       key=lambda n: (n not in WATCHED, WATCHED.index(n) if n in WATCHED else 0, n))
        for name in names:
            info = services.get(name)
            if name in ("dashboard", "router") or name.startswith("probe"):
                continue
            seen = info is not None and info.seen_alive
            alive = "up" if info and info.alive else ("**DOWN**" if seen else "absent")
            h = info.health if info else None
            if h is None:
                rows.append(f"| {name} | {alive} | | | | |")
            else:
                rows.append(f"| {name} | {alive} | {h.rate_hz:.0f} | {h.late} | {h.rejected} | "
                            f"{h.loop_p99_us:.0f} |")
        lines = ["\n".join(rows), ""]
        if status is not None:
            s = status
            lines.append(f"controller: solve QP-a {s.solve_us_a:.0f} µs, QP-b {s.solve_us_b:.0f} µs · "
                         f"power violations {s.power_violations} · fallbacks {s.fallbacks} · "
                         f"safe weights {'ON' if s.safe_weights else 'off'} · phase `{s.phase or '-'}`")
        lines.append(f"sim real-time factor: {rtf:.2f}×" if rtf is not None else "sim real-time factor: —")
        text = "\n\n".join(lines)
        if self.health.content != text:
            self.health.content = text
        ev = "\n".join(f"- t={e.stamp.sim_time:.2f}s {e.job} {_kind(e)} `{e.phase}` {e.reason}"
                       for e in list(events)[::-1])
        ev = "**job events**\n\n" + (ev or "none yet")
        if self.events.content != ev:
            self.events.content = ev

    def update_robot(self, status, age_s: float | None, fault) -> None:
        """The robot panel (hidden on the simulator) and the fault notice (shown until cleared)."""
        summary = robot_summary(status, age_s)
        if summary is None and not self.sim:
            summary = ROBOT_WAITING
        _show(self.robot_panel, summary)
        notice = fault_notice(fault, status)
        if notice is None and self.fault_box.visible:
            self.recover_note.content = ""
        _show(self.fault_text, notice)
        if self.fault_box.visible != (notice is not None):
            self.fault_box.visible = notice is not None

    def update_availability(self, alive) -> None:
        """Controls whose service is down are disabled, and the panel says why."""
        notes = []
        groups = [((self.btn_start, self.btn_stop, self.btn_reset_job), "job")]
        if self.sim:  # on the FR3 the sim's controls are hidden, not disabled
            groups.append(((self.btn_reset_sim, self.btn_push, self.btn_release), "sim"))
        for buttons, service in groups:
            up = alive(service)
            for b in buttons:
                if b.disabled == up:
                    b.disabled = not up
            if not up:
                notes.append(f"⚠ `{service}` is not running: its controls are disabled.")
        text = "\n\n".join(notes) or "all controls can act"
        if self.control_note.content != text:
            self.control_note.content = text

    def say(self, text: str) -> None:
        self.feedback.content = text


def _show(handle, text: str | None) -> None:
    """Show ``text`` in a markdown handle, or hide it for None (writes only what changed)."""
    if text is not None and handle.content != text:
        handle.content = text
    if handle.visible != (text is not None):
        handle.visible = text is not None


def _kind(event) -> str:
    from a3cqp.v1 import job_pb2

    return job_pb2.JobEvent.Kind.Name(event.kind).lower()
