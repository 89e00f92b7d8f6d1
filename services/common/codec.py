"""Protocol Buffers encoding with validation: the only way payloads enter a service.

:func:`decode` either returns a message that is safe to use or raises :class:`Rejected` with a
short reason; the bus layer counts and rate-limit-logs rejections, so bad input never kills a
service.  Validation checks the lengths of the fixed-size arrays, that every float is finite and
within its physically plausible range (:data:`RANGES`), that quaternions are unit (within a
tolerance; consumers re-normalize), and that every enum holds one of its declared values (proto3
parses any number into an enum field).  :func:`decoder` gives the decoding function of one message
type, its checks compiled once into straight-line code; the rules themselves are :func:`_check`.
"""

from __future__ import annotations

import itertools
import keyword
import math
from collections.abc import Callable

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError, Message
from google.protobuf.message_factory import GetMessageClass

from a3cqp.v1 import agent_pb2, common_pb2, control_pb2, job_pb2, state_pb2

MAX_PAYLOAD_BYTES = 8 * 1024 * 1024
QUATERNION_TOLERANCE = 1e-2

# Exact lengths of repeated fields; an empty field is accepted only where listed in OPTIONAL.
FIELD_LENGTHS: dict[type, dict[str, int]] = {
    common_pb2.Pose: {"position": 3, "quaternion": 4},
    state_pb2.JointState: {"q": 7, "dq": 7, "tau_ext": 7, "tau": 7},
    state_pb2.FtWrench: {"wrench": 6},
    control_pb2.TorqueCommand: {"tau": 7},
    control_pb2.OperatorWrench: {"wrench": 6},
    agent_pb2.AgentObservation: {"e_x": 6, "f_env": 6, "f_ope": 6, "xdot": 6},
    agent_pb2.AgentOutput: {"action": 4},
    job_pb2.JobControl: {"approach_error": 4},
    state_pb2.ObjectPose: {"half_extents": 3},
}
OPTIONAL: dict[type, set[str]] = {
    state_pb2.JointState: {"tau"},
    agent_pb2.AgentOutput: {"action"},
    control_pb2.SimControl: {"hole_offset"},
    job_pb2.JobControl: {"approach_error"},
}
REQUIRED_SUBMESSAGES: dict[type, tuple[str, ...]] = {
    job_pb2.JobTarget: ("pose",),
}
# Physical plausibility: a value outside its range is no reading or command of this system but a
# corrupt or hostile payload, whatever the configuration (the services check their configured
# limits on top: the sim clamps torques to robot.tau_max and bounds the operator's wrench, the
# controller puts the agents' weights back on the simplex).  Generous on purpose.
RANGES: dict[type, dict[str, tuple[float, float]]] = {
    common_pb2.Pose: {"position": (-100.0, 100.0)},
    state_pb2.JointState: {"q": (-10.0, 10.0), "dq": (-100.0, 100.0), "tau_ext": (-1e4, 1e4),
                           "tau": (-1e4, 1e4)},
    state_pb2.FtWrench: {"wrench": (-1e5, 1e5)},
    control_pb2.TorqueCommand: {"tau": (-1e4, 1e4)},
    control_pb2.OperatorWrench: {"wrench": (-1e4, 1e4), "duration_s": (0.0, 1e6)},
    control_pb2.SimControl: {"hole_offset": (-1.0, 1.0)},
    agent_pb2.AgentObservation: {"e_x": (-1e5, 1e5), "f_env": (-1e5, 1e5), "f_ope": (-1e5, 1e5),
                                 "xdot": (-1e5, 1e5)},
    job_pb2.JobControl: {"approach_error": (-1.0, 1.0), "approach_tolerance": (0.0, 1.0)},
    state_pb2.ObjectPose: {"half_extents": (0.0, 100.0)},
}
RANGE_SLACK = 1e-9  # rounding
# (The agents' weights and f_d are checked by the controller, which must count a refused answer as
# answered, so that lockstep does not wait for it.)
SIM_CONTROL_OFFSET_LEN = 5


class Rejected(ValueError):
    """A payload that does not decode or fails validation."""


def encode(msg: Message) -> bytes:
    return msg.SerializeToString()


def decode(cls: type, data: bytes) -> Message:
    """Parse ``data`` as ``cls`` and validate it; raise :class:`Rejected` with the reason."""
    return decoder(cls)(data)


def decoder(cls: type) -> Callable[[bytes], Message]:
    """``decode(cls, ·)`` for one message type, built once per type: a subscriber looks it up
    when it subscribes, not per sample."""
    decode_one = _DECODERS.get(cls)
    if decode_one is None:
        decode_one = _DECODERS.setdefault(cls, _make_decoder(cls))
    return decode_one


def _make_decoder(cls: type) -> Callable[[bytes], Message]:
    parse, accept, name = cls.FromString, _acceptor(cls), cls.DESCRIPTOR.full_name
    limit = MAX_PAYLOAD_BYTES

    def decode_one(data: bytes) -> Message:
        if len(data) > limit:
            raise Rejected(f"payload of {len(data)} bytes exceeds {limit}")
        try:
            msg = parse(data)
        except (DecodeError, ValueError, RuntimeError) as exc:
            raise Rejected(f"does not decode as {name}: {exc}") from None
        if not accept(msg):
            _check(msg, "")  # raises, with the reason
        return msg

    return decode_one


_DECODERS: dict[type, Callable[[bytes], Message]] = {}


def _plan(cls: type) -> tuple:
    """Per message type, the checks to run: built once, so validation stays cheap at 1 kHz."""
    plan = _PLANS.get(cls)
    if plan is not None:
        return plan
    lengths = FIELD_LENGTHS.get(cls, {})
    optional = OPTIONAL.get(cls, set())
    ranges = RANGES.get(cls, {})
    floats, lists, messages, enums = [], [], [], []
    for field in cls.DESCRIPTOR.fields:
        repeated = field.is_repeated
        is_float = field.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)
        bounds = ranges.get(field.name)
        if bounds is not None:
            bounds = (bounds[0] - RANGE_SLACK, bounds[1] + RANGE_SLACK)
        if repeated and (is_float or field.name in lengths):
            lists.append((field.name, lengths.get(field.name), field.name in optional, is_float, bounds))
        elif is_float:
            floats.append((field.name, bounds))
        elif field.type == FieldDescriptor.TYPE_MESSAGE:
            is_map = field.message_type.GetOptions().map_entry
            if not is_map:
                messages.append((field.name, repeated, GetMessageClass(field.message_type)))
        elif field.type == FieldDescriptor.TYPE_ENUM:  # proto3 parses any number: only declared ones
            enums.append((field.name, repeated, frozenset(v.number for v in field.enum_type.values),
                          field.enum_type.full_name))
    plan = (tuple(floats), tuple(lists), tuple(messages), REQUIRED_SUBMESSAGES.get(cls, ()), tuple(enums))
    _PLANS[cls] = plan
    return plan


_PLANS: dict[type, tuple] = {}


def _range(bounds: tuple[float, float]) -> str:
    return f"[{bounds[0] + RANGE_SLACK:g}, {bounds[1] - RANGE_SLACK:g}]"


def validate(msg: Message, path: str = "") -> None:
    """Raise :class:`Rejected` if ``msg`` has a wrong length, a non-finite value or a bad pose."""
    if not _acceptor(type(msg))(msg):
        _check(msg, path)


def _check(msg: Message, path: str) -> None:
    """The rules of :func:`validate`, one by one: raise :class:`Rejected` at the first broken one,
    with its reason.  This is the definition; :func:`_acceptor` only decides faster that none is
    broken."""
    cls = type(msg)
    floats, lists, messages, required, enums = _plan(cls)
    for name, repeated, declared, enum_name in enums:
        for number in (getattr(msg, name) if repeated else (getattr(msg, name),)):
            if number not in declared:
                raise Rejected(f"{path}{name}: {number} is not a value of {enum_name}")
    for name in required:
        if not msg.HasField(name):
            raise Rejected(f"{path}{name}: missing")
    for name, bounds in floats:
        value = getattr(msg, name)
        if not math.isfinite(value):
            raise Rejected(f"{path}{name}: non-finite value")
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            raise Rejected(f"{path}{name}: {value!r} out of the range {_range(bounds)}")
    for name, length, optional, is_float, bounds in lists:
        value = getattr(msg, name)
        n = len(value)
        if length is not None and n != length and not (n == 0 and optional):
            raise Rejected(f"{path}{name}: length {n}, expected {length}")
        if not (is_float and n):
            continue
        values = value[:]  # one pass over the container; then sum/min/max run in C
        # A sum is non-finite iff some element is (or the values are absurdly large).
        if not math.isfinite(sum(values)):
            raise Rejected(f"{path}{name}: non-finite value")
        if bounds is not None and not (bounds[0] <= min(values) and max(values) <= bounds[1]):
            raise Rejected(f"{path}{name}: a value out of the range {_range(bounds)}")
    for name, repeated, _cls in messages:
        if repeated:
            for i, item in enumerate(getattr(msg, name)):
                _check(item, f"{path}{name}[{i}].")
        elif msg.HasField(name):
            _check(getattr(msg, name), f"{path}{name}.")
    if cls is common_pb2.Pose and len(msg.quaternion) == 4:
        norm = math.sqrt(sum(v * v for v in msg.quaternion))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise Rejected(f"{path}quaternion: norm {norm:.4f} is not 1")
    if cls is control_pb2.SimControl and len(msg.hole_offset) not in (0, SIM_CONTROL_OFFSET_LEN):
        raise Rejected(f"{path}hole_offset: length {len(msg.hole_offset)}, expected 0 or 5")


# -- the fast path ---------------------------------------------------------------------------
# Every sample a service receives is validated, up to 1 kHz per key, and the interpreted walk of
# :func:`_check` over a plan takes several times as long as parsing the payload.  :func:`_acceptor`
# turns a type's plan into one straight-line function (its submessages inlined) that answers only
# "all rules hold"; when it says no, :func:`_check` runs to find the reason.  Each of its tests is
# the rule's own expression in :func:`_check`, or one that fails whenever that one fails, so it
# never accepts what :func:`_check` rejects (``tests/common/test_codec.py`` checks that they agree).

def _acceptor(cls: type) -> Callable[[Message], bool]:
    """A function ``accept(msg) -> bool``: True iff ``msg`` (of type ``cls``) passes every rule."""
    accept = _ACCEPTORS.get(cls)
    if accept is None:
        accept = _ACCEPTORS.setdefault(cls, _compile_acceptor(cls))
    return accept


_ACCEPTORS: dict[type, Callable[[Message], bool]] = {}


def _compile_acceptor(cls: type) -> Callable[[Message], bool]:
    env: dict[str, object] = {"isfinite": math.isfinite, "sqrt": math.sqrt,
                              "accept_any": lambda msg: _acceptor(type(msg))(msg)}
    lines = ["def accept(m0):"]
    names = itertools.count(1)

    def const(value: float) -> str:
        if math.isfinite(value):
            return repr(float(value))
        name = f"c{next(names)}"
        env[name] = value
        return name

    def attr(var: str, name: str) -> str:
        return f"getattr({var}, {name!r})" if keyword.iskeyword(name) else f"{var}.{name}"

    def emit(cls: type, var: str, pad: str, inlined: tuple[type, ...]) -> None:
        floats, lists, messages, required, enums = _plan(cls)
        out = lines.append
        for name, repeated, declared, _enum_name in enums:
            values = f"e{next(names)}"
            env[values] = declared
            test = (f"set({attr(var, name)}) <= {values}" if repeated
                    else f"{attr(var, name)} in {values}")
            out(f"{pad}if not {test}: return False")
        for name in required:
            out(f"{pad}if not {var}.HasField({name!r}): return False")
        for name, bounds in floats:
            value = attr(var, name)
            if bounds is None:
                out(f"{pad}if not isfinite({value}): return False")
            elif math.isfinite(bounds[0]) and math.isfinite(bounds[1]):  # NaN and inf fail too
                out(f"{pad}if not {const(bounds[0])} <= {value} <= {const(bounds[1])}: return False")
            else:
                out(f"{pad}if not (isfinite({value}) and {const(bounds[0])} <= {value} "
                    f"<= {const(bounds[1])}): return False")
        items: dict[str, str] = {}
        for name, length, optional, is_float, bounds in lists:
            if not is_float:  # a length only
                n = f"len({attr(var, name)})"
                allowed = f"({n} == {length} or {n} == 0)" if optional else f"{n} == {length}"
                out(f"{pad}if not {allowed}: return False")
                continue
            values = items[name] = f"v{next(names)}"
            out(f"{pad}{values} = {attr(var, name)}[:]")
            if length is not None:
                allowed = (f"(len({values}) == {length} or not {values})" if optional
                           else f"len({values}) == {length}")
                out(f"{pad}if not {allowed}: return False")
            test = f"isfinite(sum({values}))"
            if bounds is not None:
                test += (f" and {const(bounds[0])} <= min({values})"
                         f" and max({values}) <= {const(bounds[1])}")
            if length and not optional:  # never empty here
                out(f"{pad}if not ({test}): return False")
            else:
                out(f"{pad}if {values} and not ({test}): return False")
        for name, repeated, sub in messages:
            if not _has_rules(sub):
                continue
            item = f"m{next(names)}"
            if repeated:
                out(f"{pad}for {item} in {attr(var, name)}:")
            else:
                out(f"{pad}if {var}.HasField({name!r}):")
                out(f"{pad}    {item} = {attr(var, name)}")
            if sub in inlined:  # a recursive type: no inlining, a call per level
                out(f"{pad}    if not accept_any({item}): return False")
            else:
                emit(sub, item, pad + "    ", (*inlined, sub))
        if cls is common_pb2.Pose:
            q, x = items["quaternion"], [f"x{next(names)}" for _ in range(4)]
            # The norm as _check computes it: the sum of the same squares, in the same order.
            out(f"{pad}if len({q}) == 4:")
            out(f"{pad}    {', '.join(x)} = {q}")
            out(f"{pad}    if not abs(sqrt(sum(({', '.join(f'{v} * {v}' for v in x)}))) - 1.0) "
                f"<= {const(QUATERNION_TOLERANCE)}: return False")
        if cls is control_pb2.SimControl:
            out(f"{pad}if len({items['hole_offset']}) not in (0, {SIM_CONTROL_OFFSET_LEN}): "
                "return False")

    emit(cls, "m0", "    ", (cls,))
    lines.append("    return True")
    source = "\n".join(lines)
    exec(compile(source, f"<accept {cls.DESCRIPTOR.full_name}>", "exec"), env)  # noqa: S102
    accept = env["accept"]
    accept.source = source  # for reading and tests
    return accept


def _has_rules(cls: type, seen: tuple[type, ...] = ()) -> bool:
    """Whether a message of type ``cls`` can fail any rule (else its submessages need no walk)."""
    if cls in seen:
        return True
    floats, lists, messages, required, enums = _plan(cls)
    special = cls is common_pb2.Pose or cls is control_pb2.SimControl
    return bool(floats or lists or required or enums or special) or any(
        _has_rules(sub, (*seen, cls)) for _name, _repeated, sub in messages)
