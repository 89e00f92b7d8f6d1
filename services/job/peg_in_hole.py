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

from services.job.trajectory import Segment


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

    def __init__(self, job_cfg, mouth, home, approach_error=(0.0, 0.0)):
        self.cfg, self.pcfg = job_cfg, job_cfg.peg
        self.mouth = np.asarray(mouth, dtype=float)
        self.home = np.asarray(home, dtype=float)
        error = np.array([approach_error[0], approach_error[1], 0.0])
        self.approach = self.mouth + error + [0.0, 0.0, self.pcfg.approach_height]
        self.bottom = self.mouth + error - [0.0, 0.0, self.pcfg.insert_target_depth]
        self.cycle = 0
        self.phase = None
        self.segment = None
        self.phase_t0 = 0.0

    def _enter(self, phase: str, t: float, goal, speed: float, start, events: list, **event) -> None:
        self.phase, self.phase_t0 = phase, t
        self.segment = Segment(start, goal, speed, t) if goal is not None else None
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
        elif (self.phase == "approach" and reached
              and np.linalg.norm(tcp - self.approach) < pc.approach_tolerance):
            self._enter("insert", t, self.bottom, pc.insert_speed, self.approach, events)
        elif self.phase == "insert":
            if tcp[2] <= self.mouth[2] - pc.success_depth:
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

    def _retract(self, t, tcp, events) -> None:
        up = np.array([tcp[0], tcp[1], self.mouth[2] + self.pcfg.retract_height])
        self._enter("retract", t, up, self.cfg.speed, tcp, events)

    @property
    def finished(self) -> bool:
        return self.phase == "done"
