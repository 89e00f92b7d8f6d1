"""Per-publisher sequence numbers, carried in each sample's Zenoh attachment.

Every :class:`~services.common.bus.TypedPublisher` is one *stream*: a random 64-bit id, the wall
clock at which it was declared, and a sequence number that counts its puts from 0.  The three go,
packed little-endian in 24 bytes, into the attachment of each sample it puts, so that a subscriber
that must see every sample (the recorder) can tell a gap from a quiet moment: a stream whose
sequence jumps from 41 to 44 lost 42 and 43 on the way.  A sample without this attachment (a tool
outside the project) is simply not sequenced.

The declaration time tells a subscriber whether the stream's beginning is its to miss: a stream
declared after the subscriber started whose first sample received is number 3 lost 0 to 2 (a
route that was not yet set up, most often); a stream declared before is joined in its middle.
"""

from __future__ import annotations

import itertools
import os
import struct
import time
from typing import NamedTuple

_HEADER = struct.Struct("<QqQ")  # stream id, declared at (wall clock, ns), sequence number
SIZE = _HEADER.size


class Stamp(NamedTuple):
    """What a sample's attachment says about where it comes from."""

    stream: int
    declared_ns: int
    sequence: int


class StreamCounter:
    """One publisher's stream: ``next_attachment()`` gives the bytes of its next sample."""

    def __init__(self):
        self.stream = int.from_bytes(os.urandom(8), "little")
        self.declared_ns = time.time_ns()
        self._count = itertools.count()  # next() is atomic in CPython: safe from several threads
        self._pack = _HEADER.pack

    def next_attachment(self) -> bytes:
        return self._pack(self.stream, self.declared_ns, next(self._count))


def attachment(stamp: Stamp) -> bytes:
    """The attachment that carries ``stamp`` (:meth:`StreamCounter.next_attachment` makes these)."""
    return _HEADER.pack(*stamp)


def read_stamp(attachment: bytes | None) -> Stamp | None:
    """The stamp in ``attachment``, or None for a sample that carries none (or another format)."""
    if attachment is None or len(attachment) != SIZE:
        return None
    return Stamp(*_HEADER.unpack(attachment))
