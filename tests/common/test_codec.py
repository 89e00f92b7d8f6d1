import math

import pytest
from google.protobuf.descriptor import FieldDescriptor
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import agent_pb2, common_pb2, control_pb2, health_pb2, job_pb2, state_pb2, train_pb2
from services.common import codec


def joint_state(**over):
    msg = state_pb2.JointState(q=[0.1] * 7, dq=[0.0] * 7, tau_ext=[0.0] * 7)
    msg.stamp.step = 42
    msg.stamp.sim_time = 0.042
    for name, value in over.items():
        field = getattr(msg, name)
        del field[:]
        field.extend(value)
    return msg


def valid_messages():
    target = job_pb2.JobTarget(phase="approach", job="peg-in-hole")
    target.pose.position.extend([0.5, 0.0, 0.3])
    target.pose.quaternion.extend([1.0, 0.0, 0.0, 0.0])
    health = health_pb2.Health(service="sim", received=3)
    health.counters["received/x"] = 3
    return [
        joint_state(),
        state_pb2.FtWrench(wrench=[0, 0, 10, 0, 0, 0], frame="tool"),
        control_pb2.TorqueCommand(tau=[1.0] * 7),
        control_pb2.OperatorWrench(wrench=[0, 5, 0, 0, 0, 0], source="test"),
        control_pb2.SimControl(command=control_pb2.SimControl.RESET, scene="polishing", seed=3),
        agent_pb2.AgentObservation(e_x=[0] * 6, f_env=[0] * 6, f_ope=[0] * 6, xdot=[0] * 6),
        agent_pb2.AgentOutput(axis="z", w1=0.9, w2=0.05, w3=0.05, f_d=0.0, action=[0, 0, 0, 0]),
        target,
        job_pb2.JobEvent(job="peg-in-hole", kind=job_pb2.JobEvent.SUCCESS),
        health,
        train_pb2.RolloutSegment(worker="w0", tensors=[train_pb2.Tensor(name="r", shape=[2], data=[1, 2])]),
    ]


@pytest.mark.parametrize("msg", valid_messages(), ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    data = codec.encode(msg)
    assert codec.decode(type(msg), data) == msg


@pytest.mark.parametrize("field, values", [
    ("q", [0.0] * 6), ("dq", [0.0] * 8), ("tau_ext", []),
    ("q", [0.0] * 6 + [math.nan]), ("dq", [math.inf] + [0.0] * 6), ("tau_ext", [-math.inf] * 7),
])
def test_bad_joint_state_is_rejected(field, values):
    with pytest.raises(codec.Rejected, match=field):
        codec.decode(state_pb2.JointState, codec.encode(joint_state(**{field: values})))


def test_optional_field_may_be_empty_but_not_short():
    codec.decode(state_pb2.JointState, codec.encode(joint_state()))  # tau empty: fine
    with pytest.raises(codec.Rejected, match="tau"):
        codec.decode(state_pb2.JointState, codec.encode(joint_state(tau=[1.0] * 3)))


def test_non_finite_scalar_is_rejected():
    msg = agent_pb2.AgentOutput(axis="x", w1=math.nan, action=[0] * 4)
    with pytest.raises(codec.Rejected, match="w1"):
        codec.decode(agent_pb2.AgentOutput, codec.encode(msg))


def test_non_unit_quaternion_and_missing_pose_are_rejected():
    target = job_pb2.JobTarget()
    with pytest.raises(codec.Rejected, match="pose: missing"):
        codec.decode(job_pb2.JobTarget, codec.encode(target))
    target.pose.position.extend([0, 0, 0])
    target.pose.quaternion.extend([0.5, 0, 0, 0])
    with pytest.raises(codec.Rejected, match="quaternion"):
        codec.decode(job_pb2.JobTarget, codec.encode(target))


def test_truncated_and_garbage_payloads_are_rejected():
    data = codec.encode(joint_state())
    with pytest.raises(codec.Rejected):
        codec.decode(state_pb2.JointState, data[: len(data) // 2])
    with pytest.raises(codec.Rejected):
        codec.decode(state_pb2.JointState, b"\xff" * 40)


def test_oversized_payload_is_rejected():
    with pytest.raises(codec.Rejected, match="exceeds"):
        codec.decode(state_pb2.JointState, b"\x00" * (codec.MAX_PAYLOAD_BYTES + 1))


def test_nested_messages_are_validated():
    seg = train_pb2.RolloutSegment(tensors=[train_pb2.Tensor(name="r", shape=[1], data=[math.nan])])
    with pytest.raises(codec.Rejected, match=r"tensors\[0\]\.data"):
        codec.decode(train_pb2.RolloutSegment, codec.encode(seg))


def test_an_undeclared_enum_value_is_rejected():
    """proto3 parses any number into an enum field; a consumer naming it (the dashboard's event
    list, the run report) would fail on one it does not declare."""
    event = job_pb2.JobEvent(job="peg-in-hole", kind=253748, phase="insert")
    with pytest.raises(codec.Rejected, match=r"kind: 253748 is not a value of a3cqp.v1.JobEvent.Kind"):
        codec.decode(job_pb2.JobEvent, codec.encode(event))
    event.kind = job_pb2.JobEvent.SUCCESS
    assert codec.decode(job_pb2.JobEvent, codec.encode(event)).kind == job_pb2.JobEvent.SUCCESS


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512), st.sampled_from([type(m) for m in valid_messages()]))
def test_random_bytes_never_escape_as_other_errors(data, cls):
    try:
        msg = codec.decode(cls, data)
    except codec.Rejected:
        return
    codec.validate(msg)  # whatever decoded is valid


def test_every_message_of_the_schema_has_a_key():
    from services.common.keys import KEY_TABLE

    keyed = {spec.message for spec in KEY_TABLE.values()}
    carried = {common_pb2.Stamp, common_pb2.Pose, state_pb2.ObjectPose, train_pb2.Tensor}
    for module in (agent_pb2, control_pb2, health_pb2, job_pb2, state_pb2, train_pb2):
        for name in module.DESCRIPTOR.message_types_by_name:
            cls = getattr(module, name)
            assert cls in keyed or cls in carried, f"{name} has no key in KEY_TABLE"
            if cls not in carried:
                assert "stamp" in cls.DESCRIPTOR.fields_by_name, f"{name} carries no stamp"


def _passes_every_rule(msg) -> bool:
    try:
        codec._check(msg, "")
    except codec.Rejected:
        return False
    return True


def _float_fields(msg):
    """(message, field name, repeated) of every float field of ``msg`` and of its submessages."""
    floats = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)
    for field in msg.DESCRIPTOR.fields:
        if field.type in floats:
            yield msg, field.name, field.is_repeated
        elif field.type == FieldDescriptor.TYPE_MESSAGE and not field.message_type.GetOptions().map_entry:
            if field.is_repeated:
                for item in getattr(msg, field.name):
                    yield from _float_fields(item)
            elif msg.HasField(field.name):
                yield from _float_fields(getattr(msg, field.name))


# Values at and around every rule's edges: the ranges' ends, the slack, the unit quaternion.
_EDGES = sorted({v for ranges in codec.RANGES.values() for lo, hi in ranges.values()
                 for x in (lo, hi) for v in (x, x * (1 + 1e-12), x * (1 - 1e-12), -x, x + 1e-9)}
                | {0.0, 1.0, -1.0, 0.99, 1.01, 1e308, -1e308})
_VALUES = st.one_of(st.sampled_from(_EDGES), st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(-20, 20))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(valid_messages()), st.data())
def test_fast_acceptance_agrees_with_the_rules(valid, data):
    """The compiled acceptor says yes exactly when no rule of :func:`codec._check` is broken."""
    msg = type(valid)()
    msg.CopyFrom(valid)
    fields = list(_float_fields(msg))
    for owner, name, repeated in data.draw(st.lists(st.sampled_from(fields), max_size=4)):
        if repeated:
            field = getattr(owner, name)
            values = data.draw(st.lists(_VALUES, max_size=9) | st.lists(_VALUES, min_size=len(field),
                                                                         max_size=len(field)))
            del field[:]
            field.extend(values)
        else:
            setattr(owner, name, data.draw(_VALUES))
    assert codec._acceptor(type(msg))(msg) == _passes_every_rule(msg)
    try:
        codec.decode(type(msg), codec.encode(msg))
    except codec.Rejected:
        assert not _passes_every_rule(msg)
    else:
        assert _passes_every_rule(msg)


def test_the_reason_comes_from_the_rules():
    """A rejection found by the fast path carries the same reason as the rule that is broken."""
    bad = joint_state(dq=[0.0] * 6 + [150.0])
    with pytest.raises(codec.Rejected) as fast:
        codec.decode(state_pb2.JointState, codec.encode(bad))
    with pytest.raises(codec.Rejected) as rule:
        codec._check(bad, "")
    assert str(fast.value) == str(rule.value) == "dq: a value out of the range [-100, 100]"
