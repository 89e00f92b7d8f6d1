"""The system's two clocks (README, "Architecture") and a fixed-rate loop with deadline accounting.

``lockstep``: the simulation step ``k`` is the time; the simulator advances only when the torque
for step ``k`` has arrived.  ``realtime``: the simulator is paced by the wall clock with
:class:`RealtimePacer`; a step that starts after its deadline is counted late.
"""

from __future__ import annotations

import time

from services.common.stats import LoopTimer

SPIN_MARGIN_S = 2e-4  # sleep until this close to the deadline, then spin: sub-100 µs jitter


class RealtimePacer:
    """Calls :meth:`wait` once per period; keeps the phase (no drift) and counts late periods."""

    def __init__(self, period_s: float, late_tolerance_s: float | None = None, max_catchup: int = 20):
        """A late period is counted; the following ones run back to back until the loop is on
        the wall clock again (sim time keeps up with real time), unless it fell more than
        ``max_catchup`` periods behind: then the missed periods are dropped and the phase reset."""
        self.period = period_s
        self.max_catchup = max_catchup
        self.tolerance = period_s * 0.5 if late_tolerance_s is None else late_tolerance_s
        self.late = 0
        self.ticks = 0
        self.timer = LoopTimer()
        self._next = None
        self._last = None

    def start(self) -> None:
        self._next = time.perf_counter() + self.period
        self._last = time.perf_counter()

    def wait(self) -> bool:
        """Block until the next period starts; return False if this period was already late."""
        if self._next is None:
            self.start()
        now = time.perf_counter()
        self.timer.record(now - self._last)
        on_time = now <= self._next + self.tolerance
        if not on_time:
            self.late += 1
            missed = int((now - self._next) // self.period)
            if missed > self.max_catchup:  # hopelessly behind: drop the backlog
                self._next += missed * self.period
        remaining = self._next - now
        if remaining > SPIN_MARGIN_S:
            time.sleep(remaining - SPIN_MARGIN_S)
        while time.perf_counter() < self._next:
            pass
        self._last = time.perf_counter()
        self._next += self.period
        self.ticks += 1
        return on_time

    @property
    def late_fraction(self) -> float:
        return self.late / self.ticks if self.ticks else 0.0


STALE_RESYNC = 3
"""A consumer of a step-ordered stream (the controller's ``state/joints``, an agent's
``agent/obs``) rejects a step older than the last one it used; this many older steps in a row mean
the stream itself went back (a restarted simulator counts from 0 again, or one bogus far-future
step got in before): the consumer then follows the stream afresh, as after a new episode."""
