"""Gaps in the publishers' sequence numbers: the samples a recording missed.

Each sample of the project's publishers carries its stream's id and sequence number
(:mod:`services.common.sequence`).  :class:`GapTracker` follows every stream of every channel in the
order the recorder received them and reports each hole as a :class:`Gap` (from, to, count), which
the recorder writes into the MCAP file as a ``Metadata`` record named :data:`GAP_RECORD`:

========== ============================================================================
``topic``   the channel (the Zenoh key)
``stream``  the publisher's stream id, 16 hex digits
``from``    the first missing sequence number
``to``      the last missing sequence number
``count``   ``to - from + 1``
``at_ns``   the wall clock at which the recorder noticed it (the next sample's arrival)
========== ============================================================================

A stream declared after the recording started whose first sample is not number 0 lost its
beginning (a gap from 0); a stream declared before is joined where the recording starts.  A sample
that arrives with a sequence number already passed (a duplicate, or out of order) is counted
(``late``), not written as a gap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from services.common.sequence import Stamp

GAP_RECORD = "a3cqp.gap"


@dataclass(frozen=True)
class Gap:
    topic: str
    stream: int
    first: int
    last: int
    at_ns: int

    @property
    def count(self) -> int:
        return self.last - self.first + 1

    def metadata(self) -> dict[str, str]:
        return {"topic": self.topic, "stream": f"{self.stream:016x}", "from": str(self.first),
                "to": str(self.last), "count": str(self.count), "at_ns": str(self.at_ns)}

    @classmethod
    def from_metadata(cls, data: dict[str, str]) -> Gap:
        return cls(data["topic"], int(data["stream"], 16), int(data["from"]), int(data["to"]),
                   int(data["at_ns"]))


@dataclass
class GapTracker:
    """The next expected sequence number of every (channel, stream); see the module docstring."""

    started_ns: int
    lost: dict[str, int] = field(default_factory=dict)     # per channel
    total: int = 0                                         # over all channels (read by other threads)
    late: dict[str, int] = field(default_factory=dict)     # per channel
    _next: dict[tuple[str, int], int] = field(default_factory=dict)

    def observe(self, topic: str, stamp: Stamp | None, at_ns: int) -> Gap | None:
        """Account for one received sample; the gap that it closes, if any."""
        if stamp is None:
            return None
        key = (topic, stamp.stream)
        expected = self._next.get(key)
        if expected is None:  # the stream's first sample
            expected = 0 if stamp.declared_ns >= self.started_ns else stamp.sequence
        if stamp.sequence < expected:
            self.late[topic] = self.late.get(topic, 0) + 1
            return None
        self._next[key] = stamp.sequence + 1
        if stamp.sequence == expected:
            return None
        gap = Gap(topic, stamp.stream, expected, stamp.sequence - 1, at_ns)
        self.lost[topic] = self.lost.get(topic, 0) + gap.count
        self.total += gap.count
        return gap

    def total_lost(self) -> int:
        return self.total

    def verdict(self) -> str:
        """``"nothing lost"`` or ``"N samples lost on K channels"``."""
        n, k = self.total_lost(), sum(1 for v in self.lost.values() if v)
        if n == 0:
            return "nothing lost"
        return f"{n} sample{'s' if n != 1 else ''} lost on {k} channel{'s' if k != 1 else ''}"
