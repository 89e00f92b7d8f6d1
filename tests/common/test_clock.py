import time

from services.common.clock import RealtimePacer
from services.common.stats import Counters, LoopTimer


def test_pacer_counts_a_late_period_and_catches_up():
    pacer = RealtimePacer(0.002)
    pacer.start()
    t0 = time.perf_counter()
    for i in range(50):
        if i == 20:
            busy_until = time.perf_counter() + 0.01  # a 10 ms hiccup: 5 periods
            while time.perf_counter() < busy_until:
                pass
        pacer.wait()
    elapsed = time.perf_counter() - t0
    assert pacer.ticks == 50
    # The hiccup and the periods run back to back to catch up with it are late; no others.
    assert 1 <= pacer.late <= 15
    # The periods missed in the hiccup are made up: 50 periods take 50 periods of wall time.
    assert 50 * 0.002 - 0.002 <= elapsed <= 50 * 0.002 + 0.004


def test_pacer_on_time_when_idle():
    pacer = RealtimePacer(0.005, late_tolerance_s=0.004)
    for _ in range(20):
        pacer.wait()
    assert pacer.late <= 1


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


def test_pacer_drops_a_hopeless_backlog():
    pacer = RealtimePacer(0.001, max_catchup=5)
    pacer.start()
    busy_until = time.perf_counter() + 0.05  # 50 periods behind: more than max_catchup
    while time.perf_counter() < busy_until:
        pass
    t0 = time.perf_counter()
    for _ in range(10):
        pacer.wait()
    # No burst of 50 back-to-back periods: after the resync the 10 periods take ~10 ms.
    assert time.perf_counter() - t0 >= 0.008
