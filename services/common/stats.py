"""Counters and loop-time statistics that every service reports in its health message."""

from __future__ import annotations

import threading
from collections import defaultdict

import numpy as np


class Counters:
    """Named monotonically increasing counters (received/<key>, rejected/<key>, late, …)."""

    def __init__(self):
        self._values: dict[str, int] = defaultdict(int)
        self._lock = threading.Lock()

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._values[name] += n

    def get(self, name: str) -> int:
        return self._values.get(name, 0)

    def total(self, prefix: str) -> int:
        """Sum of the counters named ``prefix`` or ``prefix/...``."""
        with self._lock:
            return sum(v for k, v in self._values.items() if k == prefix or k.startswith(prefix + "/"))

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._values)


class LoopTimer:
    """Loop durations in a ring buffer of the last ``capacity`` iterations: p50 / p99 in µs."""

    def __init__(self, capacity: int = 10_000):
        self._samples = np.zeros(capacity)
        self._n = 0

    def record(self, seconds: float) -> None:
        self._samples[self._n % len(self._samples)] = seconds
        self._n += 1

    @property
    def count(self) -> int:
        return self._n

    def percentiles_us(self) -> tuple[float, float]:
        n = min(self._n, len(self._samples))
        if n == 0:
            return 0.0, 0.0
        p50, p99 = np.percentile(self._samples[:n], [50, 99])
        return float(p50 * 1e6), float(p99 * 1e6)
