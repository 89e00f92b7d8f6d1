"""The collaborative peg-in-hole job (paper section VI-B-1) as a pure state machine.

home -> approach (above the nominal hole, plus the trial's approach error; switch on within the
lenient approach tolerance, so the peg usually lands on the rim) -> insert (x_d descends inside the
hole: IK guides x-y while the agents bring in FC along z on contact) -> success when the tip is
``success_depth`` below the nominal mouth -> retract straight up -> home, for ``cycles`` cycles.
The job sees only the robot's own pose (``controller/status``), never the simulator's truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.job.trajectory import Polyline, Segment, linear, min_jerk


@dataclass
class Event:
    kind: str          # "phase" | "success" | "failure"
    phase: str
    reason: str = ""
    duration_s: float = 0.0


@dataclass
class JobState:
    phase: str
    target: np.ndarray
    events: list[Event] = field(default_factory=list)


class PegInHoleJob:
    name = "peg-in-hole"

    def __init__(self, job_cfg, mouth, home, axis=(0.0, 0.0, 1.0), approach_tolerance: float | None = None,
                 approach_error=(0.0, 0.0)):
        """``mouth``: centre of the bore's top face; ``axis``: unit vector out of the bore;
        ``approach_error``: (dx, dy) [m] of an imperfectly taught approach pose — the insertion
        then moves diagonally to the true hole and usually touches down on the rim."""
        self.cfg, self.pcfg = job_cfg, job_cfg.peg
        self.mouth = np.asarray(mouth, dtype=float)
        self.axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        self.home = np.asarray(home, dtype=float)
        self.tolerance = approach_tolerance or self.pcfg.approach_tolerance
        error = np.array([approach_error[0], approach_error[1], 0.0])
        self.approach = self.mouth + self.pcfg.approach_height * self.axis + error
        self.bottom = self.mouth - self.pcfg.insert_target_depth * self.axis
        self.cycle = 0
        self.phase = None
        self.segment = None
        self.phase_t0 = 0.0

    def _enter(self, phase: str, t: float, goal, speed: float, start, events: list, profile=min_jerk,
               **event) -> None:
        self.phase, self.phase_t0 = phase, t
        self.segment = Segment(start, goal, speed, t, profile=profile) if goal is not None else None
        events.append(Event("phase", phase, **event))

    def update(self, t: float, tcp) -> JobState:
        tcp = np.asarray(tcp, dtype=float)
        events: list[Event] = []
        c, pc = self.cfg, self.pcfg
        if self.phase is None:
            self._enter("home", t, self.home, c.speed, tcp, events)
        elapsed = t - self.phase_t0
        reached = self.segment is not None and self.segment.done(t)
        if self.phase == "home" and reached and np.linalg.norm(tcp - self.home) < c.arrive_tolerance:
            self._enter("approach", t, self.approach, c.speed, self.home, events)
        elif self.phase == "approach" and np.linalg.norm(tcp - self.approach) < self.tolerance:
            # Lenient: the switch comes while still moving, so the peg usually lands on the rim.
            self._enter("insert", t, None, pc.insert_speed, tcp, events)
            # at a constant speed (the peg meets the rim at insert_speed, not min-jerk's 1.9x peak),
            # diagonally to the bore's axis just inside the mouth, then straight down it
            aligned = self.mouth - pc.insert_align_depth * self.axis
            self.segment = Polyline([tcp, aligned, self.bottom], pc.insert_speed, t, profile=linear)
        elif self.phase == "insert":
            if self.depth(tcp) >= pc.success_depth:
                events.append(Event("success", "insert", duration_s=elapsed))
                self._retract(t, tcp, events)
            elif elapsed > pc.insert_timeout_s:
                events.append(Event("failure", "insert", reason="insertion timeout", duration_s=elapsed))
                self._retract(t, tcp, events)
        elif self.phase == "retract" and reached:
            self.cycle += 1
            if c.cycles and self.cycle >= c.cycles:
                self._enter("done", t, None, c.speed, tcp, events)
            else:
                self._enter("home", t, self.home, c.speed, tcp, events)
        if self.phase in ("home", "approach", "retract") and elapsed > c.phase_timeout_s:
            events.append(Event("failure", self.phase, reason=f"{self.phase} timeout", duration_s=elapsed))
            self._enter("done", t, None, c.speed, tcp, events)
        if self.segment is not None:
            target = self.segment.at(t)
        else:
            target = self.home if self.phase == "done" else tcp
        return JobState(self.phase, target, events)

    def depth(self, tcp) -> float:
        """How deep the tip is below the mouth, along the bore axis [m]."""
        return float((self.mouth - np.asarray(tcp)) @ self.axis)

    def _retract(self, t, tcp, events) -> None:
        up = tcp + (self.depth(tcp) + self.pcfg.retract_height) * self.axis  # straight out of the bore
        self._enter("retract", t, up, self.cfg.speed, tcp, events)

    @property
    def finished(self) -> bool:
        return self.phase == "done"
