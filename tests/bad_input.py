"""Bad input for the services' handlers, shared by the ``tests/<service>/test_bad_input*``
files (import as ``from bad_input import …``).

:func:`bad_payloads` draws, from one valid message of a key, what a broken or hostile publisher
could send: random bytes, a truncated or bit-flipped encoding, an oversized payload, a repeated
field of the wrong length, NaN/inf, a value out of its plausible range, every value scaled up (in
range but beyond the configured limits), a stale or future step.  :func:`isolated_bus` is a real
:class:`~services.common.bus.Bus` on a Zenoh session linked to nothing, whose handlers the tests
drive with :meth:`~services.common.bus.Bus.inject`: the same checks as samples from the network,
synchronously.  :class:`Capture` stands in for a publisher, to read what a service sent.
"""

from __future__ import annotations

import math

from google.protobuf.descriptor import FieldDescriptor
from hypothesis import strategies as st

from services.common import codec
from services.common.bus import Bus

KINDS = ("random", "truncated", "bitflip", "oversized", "length", "nonfinite", "range", "scale", "step")
OVERSIZED = b"\x0a" * (codec.MAX_PAYLOAD_BYTES + 1)
_FLOATS = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)


def isolated_bus(cfg, service: str = "under-test") -> Bus:
    """A Bus with no link to anyone (no router, no listener) and no health thread."""
    return Bus(service, cfg, health=False, connect=[], listen=[])


class Capture:
    """Records what a service publishes (assign it in place of one of its publishers)."""

    def __init__(self):
        self.items: list = []

    def put(self, msg) -> None:
        self.items.append(msg)

    def put_bytes(self, data: bytes) -> None:
        self.items.append(data)

    @property
    def last(self):
        return self.items[-1] if self.items else None


def counts(bus: Bus, key: str) -> tuple[int, int]:
    """(received, rejected) of ``key`` on ``bus``."""
    return bus.counters.get(f"received/{key}"), bus.counters.get(f"rejected/{key}")


def decodes(cls: type, payload: bytes) -> bool:
    try:
        codec.decode(cls, payload)
    except codec.Rejected:
        return False
    return True


def assert_accounted(bus: Bus, key: str, cls: type, payload: bytes, before: tuple[int, int]) -> None:
    """The sample was received or rejected, rejected if the codec refuses it, and the rejections
    show in the health message."""
    received, rejected = counts(bus, key)
    assert received + rejected > sum(before), "the sample was neither received nor rejected"
    if not decodes(cls, payload):
        assert rejected == before[1] + 1 and received == before[0], (received, rejected, before)
    health = bus.health_message()
    assert health.rejected == sum(v for k, v in bus.counters.snapshot().items() if k.startswith("rejected/"))


def inject_accounted(data, bus: Bus, key: str, cls: type, valid) -> None:
    """Draw a bad variant of ``valid`` (:func:`bad_payloads`), hand it to ``bus``'s one subscriber of
    ``key`` and check it was accounted for (:func:`assert_accounted`)."""
    _kind, payload = data.draw(bad_payloads(valid))
    before = counts(bus, key)
    assert bus.inject(key, payload) == 1
    assert_accounted(bus, key, cls, payload, before)


def _leaves(msg, path=()):
    """(path, field) of every float field, nested messages (stamp, pose) included."""
    for field in msg.DESCRIPTOR.fields:
        if field.type == FieldDescriptor.TYPE_MESSAGE:
            if not field.is_repeated and not field.message_type.GetOptions().map_entry:
                yield from _leaves(getattr(msg, field.name), (*path, field.name))
        elif field.type in _FLOATS:
            yield (*path, field.name), field


def _parent(msg, path):
    for name in path[:-1]:
        msg = getattr(msg, name)
    return msg


def _set(parent, field, values) -> None:
    if field.is_repeated:
        container = getattr(parent, field.name)
        del container[:]
        container.extend(values)
    else:
        setattr(parent, field.name, values[0])


_finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e3, max_value=1e3)
_fraction = st.floats(0.0, 1.0, exclude_max=True)


def _index(draw, n: int) -> int:
    """An index into ``n`` items whose draw does not depend on ``n`` (the valid message may change
    between examples, with the state of the service: hypothesis needs the same draws)."""
    return min(int(draw(_fraction) * n), n - 1)


@st.composite
def bad_payloads(draw, valid):
    """(kind, payload) of a bad sample derived from the valid message ``valid``."""
    kind = draw(st.sampled_from(KINDS))
    data = valid.SerializeToString()
    if kind == "random":
        return kind, draw(st.binary(max_size=300))
    if kind == "truncated":
        return kind, data[:_index(draw, len(data))]
    if kind == "bitflip":
        if not data:
            return kind, b"\xff"
        i = _index(draw, len(data))
        return kind, data[:i] + bytes([data[i] ^ (1 << draw(st.integers(0, 7)))]) + data[i + 1:]
    if kind == "oversized":
        return kind, OVERSIZED
    msg = type(valid)()
    msg.CopyFrom(valid)
    leaves = list(_leaves(msg))
    if kind == "length":
        sized = [(p, f) for p, f in leaves if f.name in codec.FIELD_LENGTHS.get(type(_parent(msg, p)), {})]
        if sized:
            path, field = draw(st.sampled_from(sized))
            expected = codec.FIELD_LENGTHS[type(_parent(msg, path))][field.name]
            n = draw(st.integers(1, 40).filter(lambda k: k != expected))
            _set(_parent(msg, path), field, draw(st.lists(_finite, min_size=n, max_size=n)))
    elif kind == "nonfinite" and leaves:
        path, field = draw(st.sampled_from(leaves))
        parent = _parent(msg, path)
        bad = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        values = list(getattr(parent, field.name)) if field.is_repeated else [0.0]
        values = values or [0.0]
        values[_index(draw, len(values))] = bad
        _set(parent, field, values)
    elif kind == "range":
        ranged = [(p, f) for p, f in leaves if f.name in codec.RANGES.get(type(_parent(msg, p)), {})]
        if ranged:
            path, field = draw(st.sampled_from(ranged))
            parent = _parent(msg, path)
            lo, hi = codec.RANGES[type(parent)][field.name]
            beyond = draw(st.floats(1e-3, 1e30)) * max(1.0, hi - lo)
            value = hi + beyond if draw(st.booleans()) else lo - beyond
            values = list(getattr(parent, field.name)) if field.is_repeated else [0.0]
            values = values or [0.0]
            values[_index(draw, len(values))] = value
            _set(parent, field, values)
    elif kind == "scale":
        factor = draw(st.floats(-1e3, 1e3, allow_nan=False))
        for path, field in leaves:
            if path[0] != "stamp":
                parent = _parent(msg, path)
                old = getattr(parent, field.name)
                _set(parent, field, [v * factor for v in (old if field.is_repeated else [old])])
    elif kind == "step" and any(f.name == "stamp" for f in msg.DESCRIPTOR.fields):
        msg.stamp.step = draw(st.one_of(st.integers(0, 100), st.integers(0, 2**64 - 1)))
    return kind, msg.SerializeToString()
