import pytest

from a3cqp.v1 import agent_pb2, state_pb2
from services.common.keys import AXES, KEY_TABLE, Keys


def test_keys_live_under_the_robot():
    keys = Keys("panda")
    assert keys.joints == "a3cqp/panda/state/joints"
    assert keys.cmd_torque == "a3cqp/panda/cmd/torque"
    assert keys.agent_out("rz") == "a3cqp/panda/agent/rz/out"
    assert keys.health("sim") == "a3cqp/panda/health/sim"
    assert keys.alive("sim") == "a3cqp/panda/alive/sim"
    assert Keys("fr3").joints == "a3cqp/fr3/state/joints"


def test_bad_names_are_refused():
    with pytest.raises(ValueError):
        Keys("a/b")
    with pytest.raises(ValueError):
        Keys("panda").agent_out("w")


def test_message_for_concrete_keys():
    keys = Keys("panda")
    assert keys.message_for(keys.joints) is state_pb2.JointState
    for axis in AXES:
        assert keys.message_for(keys.agent_out(axis)) is agent_pb2.AgentOutput
    assert keys.message_for("a3cqp/panda/nothing/here") is None
    assert keys.message_for("a3cqp/other/state/joints") is None


def test_table_is_unique():
    suffixes = [spec.suffix for spec in KEY_TABLE.values()]
    assert len(suffixes) == len(set(suffixes))
