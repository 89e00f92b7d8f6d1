"""Protocol Buffers encoding with validation: the only way payloads enter a service.

:func:`decode` either returns a message that is safe to use or raises :class:`Rejected` with a
short reason; the bus layer counts and rate-limit-logs rejections, so bad input never kills a
service.  Validation checks the lengths of the fixed-size arrays, that every float is finite and
within its physically plausible range (:data:`RANGES`), and that quaternions are unit (within a
tolerance; consumers re-normalize).
"""

from __future__ import annotations

import math

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import DecodeError, Message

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
    if len(data) > MAX_PAYLOAD_BYTES:
        raise Rejected(f"payload of {len(data)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    msg = cls()
    try:
        msg.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise Rejected(f"does not decode as {cls.DESCRIPTOR.full_name}: {exc}") from None
    validate(msg)
    return msg


def _plan(cls: type) -> tuple:
    """Per message type, the checks to run: built once, so validation stays cheap at 1 kHz."""
    plan = _PLANS.get(cls)
    if plan is not None:
        return plan
    lengths = FIELD_LENGTHS.get(cls, {})
    optional = OPTIONAL.get(cls, set())
    ranges = RANGES.get(cls, {})
    floats, lists, messages = [], [], []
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
                messages.append((field.name, repeated))
    plan = (tuple(floats), tuple(lists), tuple(messages), REQUIRED_SUBMESSAGES.get(cls, ()))
    _PLANS[cls] = plan
    return plan


_PLANS: dict[type, tuple] = {}


def _range(bounds: tuple[float, float]) -> str:
    return f"[{bounds[0] + RANGE_SLACK:g}, {bounds[1] - RANGE_SLACK:g}]"


def validate(msg: Message, path: str = "") -> None:
    """Raise :class:`Rejected` if ``msg`` has a wrong length, a non-finite value or a bad pose."""
    cls = type(msg)
    floats, lists, messages, required = _plan(cls)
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
        values = tuple(value)  # one pass over the container; then sum/min/max run in C
        # A sum is non-finite iff some element is (or the values are absurdly large).
        if not math.isfinite(sum(values)):
            raise Rejected(f"{path}{name}: non-finite value")
        if bounds is not None and not (bounds[0] <= min(values) and max(values) <= bounds[1]):
            raise Rejected(f"{path}{name}: a value out of the range {_range(bounds)}")
    for name, repeated in messages:
        if repeated:
            for i, item in enumerate(getattr(msg, name)):
                validate(item, f"{path}{name}[{i}].")
        elif msg.HasField(name):
            validate(getattr(msg, name), f"{path}{name}.")
    if cls is common_pb2.Pose and len(msg.quaternion) == 4:
        norm = math.sqrt(sum(v * v for v in msg.quaternion))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise Rejected(f"{path}quaternion: norm {norm:.4f} is not 1")
    if cls is control_pb2.SimControl and len(msg.hole_offset) not in (0, SIM_CONTROL_OFFSET_LEN):
        raise Rejected(f"{path}hole_offset: length {len(msg.hole_offset)}, expected 0 or 5")
