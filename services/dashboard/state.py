"""What the dashboard knows about the system, filled from Zenoh threads, read by the render thread.

Bus callbacks only store: ``controller/status`` (100 Hz; it carries the joints too) keeps its
latest raw payload, decoded and validated at the render rate (a sample costs a memcpy, not a
protobuf parse); the slow ones (health, scene, job events, a real arm's ``robot/status`` and
``robot/fault``) are decoded by the bus.
Everything here is plain data under one lock: no Viser, no Zenoh, testable alone; so are the texts
of the robot panel and the fault notice (:func:`robot_summary`, :func:`fault_notice`).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from services.common.keys import AXES

# ring-buffer columns of one controller/status sample
COL_T = 0
COL_W = slice(1, 19)        # weights_local, 6 x (w1, w2, w3)
COL_FD = slice(19, 25)
COL_EX = slice(25, 31)
COL_FENV = slice(31, 37)
COL_FOPE = slice(37, 43)
COL_DOM = slice(43, 49)     # dominant task per axis: 1 IK, 2 AC, 3 FC
N_COLS = 49

# the order of the axis selector: z first (the axis the jobs press along)
AXIS_CHOICES = ("z", "x", "y", "rx", "ry", "rz")


class History:
    """A ring buffer of controller/status samples for the plots (sim time in the first column)."""

    def __init__(self, capacity: int):
        self.buf = np.zeros((capacity, N_COLS))
        self.n = 0          # samples written so far
        self.last_t = -np.inf

    def append_status(self, msg) -> bool:
        """Append one sample; False (nothing stored) when its sim time does not advance or a field
        is short.  Sim time goes back only when a sim restarts: the history then starts over."""
        t = msg.stamp.sim_time
        if t == self.last_t:
            return False
        if t < self.last_t:
            self.n = 0
        fields = (msg.weights_local, msg.f_d, msg.e_x_local, msg.f_env_local, msg.f_ope_local,
                  msg.dominant_task)
        if any(len(f) != n for f, n in zip(fields, (18, 6, 6, 6, 6, 6), strict=True)):
            return False
        row = self.buf[self.n % len(self.buf)]
        row[COL_T] = t
        for f, cols in zip(fields, (COL_W, COL_FD, COL_EX, COL_FENV, COL_FOPE, COL_DOM), strict=True):
            row[cols] = f
        self.n += 1
        self.last_t = t
        return True

    def window(self, window_s: float) -> np.ndarray:
        """The samples of the last ``window_s`` seconds of sim time, oldest first."""
        cap = len(self.buf)
        if self.n <= cap:
            rows = self.buf[: self.n]
        else:
            start = self.n % cap
            rows = np.concatenate([self.buf[start:], self.buf[:start]])
        if len(rows) == 0:
            return rows
        return rows[rows[:, COL_T] >= rows[-1, COL_T] - window_s]


def axis_series(rows: np.ndarray, axis: str) -> dict[str, np.ndarray]:
    """The plotted series of one local axis: stacked weights, f_d, agent state and the phase strips."""
    i = AXES.index(axis)
    w = rows[:, COL_W].reshape(-1, 6, 3)[:, i, :] if len(rows) else np.zeros((0, 3))
    dom = rows[:, COL_DOM][:, i] if len(rows) else np.zeros(0)
    return {
        "t": rows[:, COL_T].copy(),
        "ik": w[:, 0].copy(),                       # stacked: IK at the bottom,
        "ik_ac": w[:, 0] + w[:, 1],                 # AC on it,
        "all": w.sum(axis=1),                       # FC on top
        "f_d": rows[:, COL_FD][:, i].copy(),
        "e_x": rows[:, COL_EX][:, i].copy(),
        "f_env": rows[:, COL_FENV][:, i].copy(),
        "f_ope": rows[:, COL_FOPE][:, i].copy(),
        "dom_ik": (dom == 1).astype(float),
        "dom_ac": (dom == 2).astype(float),
        "dom_fc": (dom == 3).astype(float),
    }


@dataclass
class ServiceInfo:
    alive: bool = False
    seen_alive: bool = False
    changes: int = 0          # liveliness transitions seen
    health: object = None     # last Health message
    health_wall: float = 0.0


@dataclass
class LiveState:
    """Latest data from the bus.  All writers and readers take ``lock``."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    status_raw: bytes | None = None
    status_seq: int = 0
    scene: object = None            # last ScenePoses
    scene_seq: int = 0
    services: dict[str, ServiceInfo] = field(default_factory=dict)
    events: deque = field(default_factory=lambda: deque(maxlen=8))
    rtf_samples: deque = field(default_factory=lambda: deque(maxlen=64))   # (wall, sim_time)
    robot_status: object = None     # last RobotStatus (a real arm only; None: the simulator)
    robot_status_wall: float = 0.0
    robot_fault: object = None      # the RobotFault not yet cleared (None: none)
    robot_seq: int = 0              # bumped by either

    # -- writers (Zenoh threads) ----------------------------------------------------------------
    def on_status_raw(self, _key: str, data: bytes) -> None:
        with self.lock:
            self.status_raw = data
            self.status_seq += 1

    def on_scene(self, msg, _key: str) -> None:
        with self.lock:
            self.scene = msg
            self.scene_seq += 1

    def on_health(self, msg, _key: str) -> None:
        with self.lock:
            info = self.services.setdefault(msg.service, ServiceInfo())
            info.health, info.health_wall = msg, time.monotonic()

    def on_alive(self, name: str, up: bool) -> None:
        with self.lock:
            info = self.services.setdefault(name, ServiceInfo())
            if info.alive != up:
                info.changes += 1
            info.alive = up
            info.seen_alive = info.seen_alive or up

    def on_event(self, msg, _key: str) -> None:
        with self.lock:
            self.events.append(msg)

    def on_robot_status(self, msg, _key: str) -> None:
        with self.lock:
            self.robot_status, self.robot_status_wall = msg, time.monotonic()
            self.robot_seq += 1

    def on_robot_fault(self, msg, _key: str) -> None:
        """A fault shows until a ``cleared`` one arrives."""
        with self.lock:
            self.robot_fault = None if msg.cleared else msg
            self.robot_seq += 1

    # -- readers ----------------------------------------------------------------------------------
    def robot(self) -> tuple[object, float | None, object]:
        """(last RobotStatus, its age in wall seconds, the active RobotFault): (None, None, None) on
        the simulator."""
        with self.lock:
            status, fault = self.robot_status, self.robot_fault
            age = time.monotonic() - self.robot_status_wall if status is not None else None
        return status, age, fault

    def is_alive(self, name: str) -> bool:
        with self.lock:
            info = self.services.get(name)
            return bool(info and info.alive)

    def note_sim_time(self, sim_time: float, wall: float | None = None) -> None:
        with self.lock:
            samples = self.rtf_samples
            if samples and sim_time < samples[-1][1]:
                samples.clear()
            samples.append((time.monotonic() if wall is None else wall, sim_time))

    def realtime_factor(self, span_s: float = 2.0) -> float | None:
        """Sim seconds per wall second over the last ``span_s`` wall seconds (None: unknown)."""
        with self.lock:
            samples = list(self.rtf_samples)
        if len(samples) < 2:
            return None
        last_wall, last_sim = samples[-1]
        first = next((s for s in samples if last_wall - s[0] <= span_s), samples[0])
        if last_wall - first[0] <= 0:
            return None
        return (last_sim - first[1]) / (last_wall - first[0])


ROBOT_STATUS_STALE_S = 3.0  # robot/status comes at 10 Hz: older than this, the panel says so
STATE_MARK = {"running": "🟢 running", "fault": "🔴 **FAULT**", "recovering": "🟡 recovering",
              "stopped": "⚪ stopped"}


def robot_summary(status, age_s: float | None = None) -> str | None:
    """The robot panel's text from the last ``robot/status``; None on the simulator (no status)."""
    if status is None:
        return None
    s = status
    state = STATE_MARK.get(s.state, f"`{s.state or '?'}`")
    rate = f"{100 * s.success_rate:.1f} %"
    if s.success_rate_min:
        rate += f" (min {100 * s.success_rate_min:.1f} %)"
    ft = "F/T ✓" if s.ft_available else "⚠ no F/T: force control off"
    lines = [f"**robot** `{s.robot or '?'}` · {state}",
             f"cycles {s.cycles} · libfranka success {rate} · compute p50 {s.compute_p50_us:.0f} µs / "
             f"p99 {s.compute_p99_us:.0f} µs",
             f"{ft} · faults {s.faults} · recoveries {s.recoveries}"
             + (f" · torque limited {s.contract_limited}" if s.contract_limited else "")]
    if age_s is not None and age_s > ROBOT_STATUS_STALE_S:
        lines.insert(0, f"⚠ no robot/status for {age_s:.0f} s (is the controller running?)")
    return "\n\n".join(lines)


def fault_notice(fault, status=None) -> str | None:
    """The fault notice: the active ``robot/fault`` (kind, detail, libfranka's errors), or, when the
    dashboard came after the fault, the status's word that the arm is in fault; None: no fault."""
    if fault is None:
        if status is None or status.state != "fault":
            return None
        return ("### ⛔ ROBOT FAULT\n\nThe arm's loop is stopped (its fault came before this dashboard "
                "started: see the controller's log). Clear the cause, then **Recover**.")
    errors = ", ".join(f"`{e}`" for e in fault.errors) or "none reported"
    return (f"### ⛔ ROBOT FAULT: {fault.kind or 'other'}\n\n{fault.detail or '(no detail)'}\n\n"
            f"libfranka errors: {errors} · at cycle {fault.step}\n\n"
            "The job holds the tool where it is. Clear the cause, then **Recover** "
            "(or `a3cqp recover`).")
