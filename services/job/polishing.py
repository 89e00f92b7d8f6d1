"""The collaborative polishing job (paper section VI-B-2) as a pure state machine.

approach (above the zone) -> contact (x_d below the plate top: FC takes over along z; the circles
wait until the tool has pressed for ``settle_s``) -> polish (circles around the zone centre);
whenever the operator pushes the tool (|f_ope| above
``guide_force``) -> guided (x_d follows the tool: admittance) -> on release, hold the taught pose
(IK) -> contact again at the new zone -> polish there.  ``circles`` circles end a zone (a cycle).
"""

from __future__ import annotations

import math

import numpy as np

from services.common.trajectory import Polyline, Segment, linear, min_jerk
from services.job.hand import OperatorHand
from services.job.peg_in_hole import Event, JobState


class PolishingJob:
    name = "polishing"

    def __init__(self, job_cfg, plate_top_center, home):
        self.cfg, self.pcfg = job_cfg, job_cfg.polish
        self.plate = np.asarray(plate_top_center, dtype=float)
        self.home = np.asarray(home, dtype=float)
        self.zone = self.plate[:2].copy()
        self.cycle = 0
        self.relocations = 0
        self.phase = None
        self.segment = None
        self.phase_t0 = 0.0
        self.hand = OperatorHand(job_cfg.guide_force, job_cfg.release_s)
        self.pressed_since = None
        self.taught = None

    def _above(self) -> np.ndarray:
        return np.array([*self.zone, self.plate[2] + self.pcfg.approach_height])

    def _pressed(self) -> np.ndarray:
        return np.array([*self.zone, self.plate[2] - self.pcfg.contact_depth])

    def _enter(self, phase, t, goal, speed, start, events, **event) -> None:
        self.phase, self.phase_t0 = phase, t
        self.segment = Segment(start, goal, speed, t) if goal is not None else None
        events.append(Event("phase", phase, **event))

    def _press_down(self, t, start, events, **event) -> None:
        """The contact phase: x_d at the job's speed to ``touch_height`` above the plate, then at a
        constant ``touch_speed`` to the pressed pose (a guarded move: the disc meets the plate at that
        speed)."""
        pc = self.pcfg
        near = np.array([*self.zone, self.plate[2] + pc.touch_height])
        start = np.asarray(start, dtype=float)
        points = [start, near, self._pressed()] if start[2] > near[2] else [start, self._pressed()]
        speeds = [self.cfg.speed, pc.touch_speed][-(len(points) - 1):]
        profiles = [min_jerk, linear][-(len(points) - 1):]
        self._enter("contact", t, None, pc.touch_speed, start, events, **event)
        self.segment = Polyline(points, speeds, t, profile=profiles)

    def update(self, t: float, tcp, f_ope_norm: float = 0.0, f_env_normal: float = 0.0) -> JobState:
        """One tick: the tool tip ``tcp``, the operator's force |f_ope| and the sensed contact force
        along the tool axis |f_env^L_z| [N]."""
        tcp = np.asarray(tcp, dtype=float)
        pressing = f_env_normal > self.cfg.contact_force
        if not pressing:
            self.pressed_since = None
        elif self.pressed_since is None:
            self.pressed_since = t
        events: list[Event] = []
        c, pc = self.cfg, self.pcfg
        if self.phase is None and tcp[2] < self.plate[2] + pc.approach_height / 2:
            self.zone = tcp[:2].copy()  # (re)started with the tool on the plate: polish on right there
            self._press_down(t, tcp, events, reason="started on the plate")
        elif self.phase is None:
            self._enter("approach", t, self._above(), c.speed, tcp, events)
        reached = self.segment is not None and self.segment.done(t)
        hand = self.hand.update(t, f_ope_norm)
        if self.hand.leading and self.phase in ("contact", "polish", "hold"):
            self._enter("guided", t, None, c.speed, tcp, events)
        if self.phase == "approach" and reached and np.linalg.norm(tcp - self._above()) < c.arrive_tolerance:
            self._press_down(t, self._above(), events)
        elif self.phase == "contact" and reached and self.pressed_since is not None \
                and t - self.pressed_since >= pc.settle_s:
            self._enter("polish", t, None, c.speed, tcp, events)
        elif self.phase == "guided":
            if hand == "released":
                self.taught = tcp.copy()
                self.zone = tcp[:2].copy()
                self.relocations += 1
                self._enter("hold", t, None, c.speed, tcp, events, reason="taught")
        elif self.phase == "hold" and t - self.phase_t0 >= pc.hold_s:
            self._press_down(t, self.taught, events)
        elif self.phase == "polish" and t - self.phase_t0 >= pc.circles * pc.circle_period_s:
            self.cycle += 1
            events.append(Event("success", "polish", duration_s=t - self.phase_t0))
            if c.cycles and self.cycle >= c.cycles:
                self._enter("done", t, self._above(), c.speed, tcp, events)
            else:
                self._enter("polish", t, None, c.speed, tcp, events)
        return JobState(self.phase, self._target(t, tcp), events)

    def _target(self, t, tcp) -> np.ndarray:
        if self.phase == "polish":
            pc = self.pcfg
            angle = 2 * math.pi * (t - self.phase_t0) / pc.circle_period_s
            # Ramp the radius in over the first quarter turn: no step in x_d.
            r = pc.circle_radius * min(1.0, (t - self.phase_t0) / (pc.circle_period_s / 4))
            return self._pressed() + [r * (math.cos(angle) - 1.0) + r, r * math.sin(angle), 0.0]
        if self.phase == "guided":
            return tcp  # the operator leads: x_d follows the tool
        if self.phase == "hold":
            return self.taught
        return self.segment.at(t) if self.segment is not None else tcp

    @property
    def finished(self) -> bool:
        return self.phase == "done" and self.segment is not None and self.segment.done(1e18)
