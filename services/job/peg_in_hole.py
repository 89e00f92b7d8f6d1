"""The collaborative peg-in-hole job (paper section VI-B-1, Fig. 7) as a pure state machine.

home -> approach (above the believed hole, plus the cycle's approach error; switch on within the
lenient approach tolerance) -> insert (x_d goes down onto the fixture where the peg is, across to the
believed bore axis while FC presses, then down it: the peg meets the rim as misaligned as the
approach left it; in the bore the target yields to the sensed side force and moment, so the peg
follows the real bore's axis, :mod:`services.job.accommodation`) -> success when the tip is
``success_depth`` below the mouth -> inserted (x_d holds; the job waits for the operator) ->
disengage (the operator's hand pulls the peg out: the agents hand the pulled axes to AC, x_d
follows the tool) -> on release, return to the approach pose
(IK) -> insert again; after ``insertions`` insertions and disengagements, home, for ``cycles``
cycles.  An insertion is timed from the first sensed contact to the success depth.  A job (re)started
with the peg already in the bore goes on from there (:meth:`PegInHoleJob.in_bore`).  If no operator
comes within ``disengage_wait_s``, the job retracts the peg straight up itself.  The job sees only
the robot's own pose and sensed forces (``controller/status``), never the simulator's truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.common.trajectory import Polyline, Segment, linear, min_jerk
from services.job.accommodation import Accommodation
from services.job.hand import OperatorHand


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
    tilt: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))  # xyzw, W, from the left


def approach_error(rng: np.random.Generator, peg_cfg) -> tuple[float, float]:
    """An error of the taught approach pose, (dx, dy) [m]: |N(approach_error_mm, approach_error_sd_mm)|
    in a uniformly random direction."""
    radius = 1e-3 * abs(rng.normal(peg_cfg.approach_error_mm, peg_cfg.approach_error_sd_mm))
    angle = rng.uniform(0.0, 2 * np.pi)
    return radius * float(np.cos(angle)), radius * float(np.sin(angle))


class PegInHoleJob:
    name = "peg-in-hole"
    senses_wrench = True  # update() takes the sensed wrench (the accommodation in the bore)

    def __init__(self, job_cfg, mouth, home, axis=(0.0, 0.0, 1.0), approach_tolerance: float | None = None,
                 approach_error=(0.0, 0.0), rng: np.random.Generator | None = None):
        """``mouth``: centre of the bore's top face as the job believes it; ``axis``: unit vector out
        of the bore; ``approach_error``: (dx, dy) [m] of an imperfectly taught approach pose, the
        peg's misalignment when it touches down; with ``rng``, each cycle draws a new one instead
        (:func:`approach_error`)."""
        self.cfg, self.pcfg = job_cfg, job_cfg.peg
        self.mouth = np.asarray(mouth, dtype=float)
        self.axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        self.home = np.asarray(home, dtype=float)
        self.tolerance = approach_tolerance or self.pcfg.approach_tolerance
        self.rng = rng
        self.approach = self._approach_pose(approach_error)
        self.bottom = self.mouth - self.pcfg.insert_target_depth * self.axis
        self.hand = OperatorHand(job_cfg.guide_force, job_cfg.release_s)
        self.accommodation = Accommodation(self.pcfg, self.axis)
        self.cycle = 0
        self.attempts = 0       # insertions begun in this cycle
        self.disengagements = 0
        self.hold = self.home
        self.phase = None
        self.segment = None
        self.phase_t0 = 0.0
        self.contact_t = None   # first sensed contact of the current insertion

    def _enter(self, phase: str, t: float, goal, speed: float, start, events: list, profile=min_jerk,
               **event) -> None:
        self.phase, self.phase_t0 = phase, t
        self.hold = np.asarray(start, dtype=float).copy()  # where the phase began
        self.segment = Segment(start, goal, speed, t, profile=profile) if goal is not None else None
        events.append(Event("phase", phase, **event))

    def update(self, t: float, tcp, f_ope_norm: float = 0.0, f_env_axial: float = 0.0,
               f_env=None) -> JobState:
        """One tick: the tool tip ``tcp``, the sensed operator force |f_ope|, the sensed contact
        force along the tool axis |f_env^L_z| [N] and, for the accommodation in the bore, the sensed
        environment wrench ``f_env`` (6, W axes at the tcp; None: no accommodation)."""
        tcp = np.asarray(tcp, dtype=float)
        events: list[Event] = []
        c, pc = self.cfg, self.pcfg
        if self.phase is None and self.in_bore(tcp):
            self._resume_in_bore(t, tcp, events)
        elif self.phase is None:
            self._enter("home", t, self.home, c.speed, tcp, events)
        elapsed = t - self.phase_t0
        reached = self.segment is not None and self.segment.done(t)
        hand = self.hand.update(t, f_ope_norm)
        if self.phase == "home" and reached and np.linalg.norm(tcp - self.home) < c.arrive_tolerance:
            if c.cycles and self.cycle >= c.cycles:
                self._enter("done", t, None, c.speed, tcp, events)
            else:
                if self.rng is not None:  # a new cycle, a newly taught approach pose
                    self.approach = self._approach_pose(approach_error(self.rng, pc))
                self._enter("approach", t, self.approach, c.speed, self.home, events)
        elif self.phase in ("approach", "return") and np.linalg.norm(tcp - self.approach) < self.tolerance:
            # Lenient: the switch comes while still moving; the peg lands on the rim misaligned.
            self._enter("insert", t, None, pc.insert_speed, tcp, events)
            self.segment = Polyline(self.insertion_path(tcp), pc.insert_speed, t, profile=linear)
            self.contact_t = None
            self.attempts += 1
        elif self.phase == "insert":
            if self.contact_t is None and f_env_axial > c.contact_force:
                self.contact_t = t
            if self.depth(tcp) >= pc.success_depth:
                timed_from = self.contact_t if self.contact_t is not None else self.phase_t0
                events.append(Event("success", "insert", reason=f"insertion {self.attempts}",
                                    duration_s=t - timed_from))
                # x_d stops where it is: a step to the tool would release IK's push on the bore wall
                # at once (one step at ~300 N in process)
                self._enter("inserted", t, None, c.speed, self._lead_limited(self.segment.at(t), tcp),
                            events, reason="waiting for the operator")
            elif elapsed > pc.insert_timeout_s:
                events.append(Event("failure", "insert", reason="insertion timeout", duration_s=elapsed))
                self._retract(t, tcp, events)
        elif self.phase == "inserted" and self.hand.leading:
            self._enter("disengage", t, None, c.speed, tcp, events, reason="the operator's hand leads")
        elif self.phase == "inserted" and elapsed > pc.disengage_wait_s:
            self._retract(t, tcp, events, reason="no operator came")
        elif self.phase == "disengage" and hand == "released":
            if self.depth(tcp) < 0.0:
                self.disengagements += 1
                self._next(t, tcp, events, reason="disengaged", duration_s=elapsed)
            else:  # let go with the peg still in the bore: wait for the hand again
                self._enter("inserted", t, None, c.speed, tcp, events, reason="released inside the bore")
        elif self.phase == "retract" and reached:
            self._next(t, tcp, events)
        timed = ("home", "approach", "return", "retract", "disengage")
        if self.phase in timed and elapsed > c.phase_timeout_s:
            events.append(Event("failure", self.phase, reason=f"{self.phase} timeout", duration_s=elapsed))
            self._enter("done", t, None, c.speed, tcp, events)
        self._accommodate(t, tcp, f_env)
        return JobState(self.phase, self._target(t, tcp), events, self.accommodation.quaternion())

    def _accommodate(self, t: float, tcp, f_env) -> None:
        """In the bore (the tip ``align_depth`` below the mouth), the target yields to the side
        wrench; out of it, the accommodation is kept while the peg is near (insert, inserted) and
        forgotten once the robot moves off in free space."""
        acc = self.accommodation
        if self.phase in ("return", "retract", "home"):
            acc.reset()
        elif f_env is not None and self.phase in ("insert", "inserted", "disengage") \
                and self.depth(tcp) > self.pcfg.align_depth:
            acc.update(t, f_env)
        else:
            acc.hold()

    def _target(self, t: float, tcp) -> np.ndarray:
        shift = self.accommodation.shift if self.phase in ("insert", "inserted") else 0.0
        if self.phase == "insert" and self.segment is not None:
            return self._lead_limited(self.segment.at(t), tcp) + shift
        if self.segment is not None:
            return self.segment.at(t) + shift
        if self.phase in ("done", "inserted"):
            return self.hold + shift
        return tcp  # disengage: the operator leads, x_d follows the tool

    def _lead_limited(self, target, tcp) -> np.ndarray:
        """The insertion's x_d no deeper than ``insert_max_lead`` below the tip along the bore axis
        (across it, it goes on): while FC held the peg on the rim the descent ran on, up to 11 mm below
        it, and when the peg came free above the bore and the agents handed the axis back to IK,
        IK's spring drove it onto the rim at 85 mm/s (125 N at 1 kHz, 58-64 N over 10 ms, seed 0
        trial 11)."""
        lead = self.depth(target) - self.depth(tcp)
        if lead > self.pcfg.insert_max_lead:
            target = target + (lead - self.pcfg.insert_max_lead) * self.axis
        return target

    def _approach_pose(self, error) -> np.ndarray:
        return self.mouth + self.pcfg.approach_height * self.axis + np.array([error[0], error[1], 0.0])

    def _next(self, t: float, tcp, events: list, **event) -> None:
        """With the peg out of the bore: the next insertion of the cycle, or home at its end."""
        if self.attempts < self.pcfg.insertions:
            self._enter("return", t, self.approach, self.cfg.speed, tcp, events, **event)
        else:
            self.cycle += 1
            self.attempts = 0
            self._enter("home", t, self.home, self.cfg.speed, tcp, events, **event)

    def insertion_path(self, tcp) -> list:
        """Down onto the fixture where the peg is (a guarded touch-down: the peg meets the rim as
        misaligned as the approach left it), across to the bore's axis ``insert_align_depth`` inside
        the mouth while FC presses, then straight down the axis."""
        aligned = self.mouth - self.pcfg.insert_align_depth * self.axis
        down = tcp + ((aligned - tcp) @ self.axis) * self.axis
        return [tcp, down, aligned, self.bottom]

    def in_bore(self, tcp) -> bool:
        """The tip below the mouth and within ``resume_radius`` of the bore's axis (as the job believes
        them): only the bore lets the peg there."""
        tcp = np.asarray(tcp, dtype=float)
        depth = self.depth(tcp)
        radial = (self.mouth - tcp) - depth * self.axis
        return depth > 0.0 and float(np.linalg.norm(radial)) < self.pcfg.resume_radius

    def _resume_in_bore(self, t: float, tcp, events: list) -> None:
        """(Re)started with the peg in the bore: deep enough, it is inserted (hold, wait for the operator);
        otherwise the insertion goes on straight down the axis from where the tip is."""
        self.attempts = 1
        why = "started with the peg in the bore"
        if self.depth(tcp) >= self.pcfg.success_depth:
            self._enter("inserted", t, None, self.cfg.speed, tcp, events, reason=why)
            return
        self._enter("insert", t, None, self.pcfg.insert_speed, tcp, events, reason=why)
        self.segment = Polyline([tcp, self.bottom], self.pcfg.insert_speed, t, profile=linear)
        self.contact_t = None

    def depth(self, tcp) -> float:
        """How deep the tip is below the mouth, along the bore axis [m]."""
        return float((self.mouth - np.asarray(tcp)) @ self.axis)

    def _retract(self, t, tcp, events, **event) -> None:
        up = tcp + (self.depth(tcp) + self.pcfg.retract_height) * self.axis  # straight out of the bore
        self._enter("retract", t, up, self.cfg.speed, tcp, events, **event)

    @property
    def finished(self) -> bool:
        return self.phase == "done"
