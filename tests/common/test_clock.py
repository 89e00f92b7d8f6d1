"""The realtime pacer and the loop statistics.

The pacer's arithmetic (late periods, catching up, dropping a hopeless backlog) is checked on a
virtual clock, where a period is exactly a period whatever else runs on the machine; one test runs
it on the real clock, with bounds that a loaded machine cannot break.
"""

import time

import pytest

from services.common import clock
from services.common.clock import RealtimePacer
from services.common.stats import Counters, LoopTimer


class VirtualClock:
    """Stands in for the ``time`` module of :mod:`services.common.clock`: ``sleep`` and
    :meth:`advance` move the time on, and each ``perf_counter`` read costs ``READ_COST_S`` (so the
    pacer's spin loop ends)."""

    READ_COST_S = 1e-6

    def __init__(self):
        self.now = 100.0

    def perf_counter(self) -> float:
        self.now += self.READ_COST_S
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 0.0)

    def advance(self, seconds: float) -> None:
        """The loop's own work, or a hiccup of the machine, that long."""
        self.now += seconds


@pytest.fixture
def virtual_clock(monkeypatch) -> VirtualClock:
    fake = VirtualClock()
    monkeypatch.setattr(clock, "time", fake)
    return fake


def run_pacer(pacer: RealtimePacer, fake: VirtualClock, periods: int, stalls: dict[int, float]) -> float:
    """``periods`` waits, each after the loop's work ``stalls.get(i, 0)``; the virtual time they took."""
    pacer.start()
    t0 = fake.now
    for i in range(periods):
        fake.advance(stalls.get(i, 0.0))
        pacer.wait()
    return fake.now - t0


def test_pacer_counts_a_late_period_and_catches_up(virtual_clock):
    period = 0.002
    pacer = RealtimePacer(period)
    elapsed = run_pacer(pacer, virtual_clock, 50, {20: 5 * period})  # a 10 ms hiccup: 5 periods
    assert pacer.ticks == 50
    # The hiccup's period and the ones run back to back to catch up with it are late (more than
    # half a period past their deadlines: 8, 6, 4 and 2 ms); no others.
    assert pacer.late == 4
    # The periods missed in the hiccup are made up: 50 periods take 50 periods, not 55.
    assert elapsed == pytest.approx(50 * period, abs=1e-4)


def test_pacer_on_time_when_idle(virtual_clock):
    period = 0.005
    pacer = RealtimePacer(period, late_tolerance_s=0.004)
    elapsed = run_pacer(pacer, virtual_clock, 20, dict.fromkeys(range(20), 0.6 * period))  # work < period
    assert pacer.late == 0
    assert elapsed == pytest.approx(20 * period, abs=1e-4)


def test_pacer_drops_a_hopeless_backlog(virtual_clock):
    period = 0.001
    pacer = RealtimePacer(period, max_catchup=5)
    pacer.start()
    virtual_clock.advance(50 * period)  # 50 periods behind: more than max_catchup
    t0 = virtual_clock.now
    for _ in range(10):
        pacer.wait()
    # Only the stalled period is late: no burst of 50 back-to-back periods, the phase is reset and
    # the 10 periods take 9-10 periods (the first one ends at once, on the new phase).
    assert pacer.late == 1
    assert 9 * period - 1e-4 <= virtual_clock.now - t0 <= 10 * period + 1e-4


def test_pacer_waits_on_the_real_clock():
    """The pacer on the real clock returns no wait before its deadline (a bound no load can break),
    and 50 periods of 2 ms take about 100 ms. Late periods are made up, so only the last wake-up's
    delay and a stall beyond ``max_catchup`` (20 periods) add to that; with CPU-bound processes
    beside it on the shared 2-core machine, single stalls of ~50 ms were seen. The upper bound
    leaves 0.25 s (five such stalls) and still fails a pacer that waits several times too long."""
    period, periods = 0.002, 50
    pacer = RealtimePacer(period)
    t_start = time.perf_counter()
    pacer.start()
    returns = []
    for _ in range(periods):
        pacer.wait()
        returns.append(time.perf_counter())
    early = [k for k, t in enumerate(returns, 1) if t < t_start + k * period]
    assert not early, f"waits returned before their deadlines: {early}"
    assert returns[-1] - t_start <= periods * period + 0.25


def test_loop_timer_percentiles():
    timer = LoopTimer(capacity=100)
    assert timer.percentiles_us() == (0.0, 0.0)
    for i in range(1, 201):
        timer.record(i * 1e-6)  # the ring keeps the last 100: 101..200 us
    p50, p99 = timer.percentiles_us()
    assert 149 <= p50 <= 152 and 198 <= p99 <= 200
    assert timer.count == 200


def test_counters():
    counters = Counters()
    counters.add("rejected/a")
    counters.add("rejected/b", 2)
    counters.add("received/a")
    assert counters.total("rejected") == 3
    assert counters.get("received/a") == 1
    assert counters.snapshot() == {"rejected/a": 1, "rejected/b": 2, "received/a": 1}
