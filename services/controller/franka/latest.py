"""A lock-free latest value: the bus callbacks write it, the 1 kHz loop reads it.

A write rebinds one attribute to a new immutable tuple and a read takes that reference: both are
atomic in CPython, so the loop never waits on a lock a callback holds, and never sees half a value.
There is no queue: an older value is simply replaced.
"""

from __future__ import annotations

import time


class LatestValue:
    __slots__ = ("_item",)

    def __init__(self):
        self._item = None  # (monotonic time it was set, value)

    def set(self, value) -> None:
        self._item = (time.monotonic(), value)

    def clear(self) -> None:
        self._item = None

    def get(self):
        """(time it was set [s, time.monotonic], value), or None when nothing was set."""
        return self._item
