"""The controller's inputs are checked once, where they enter (inputs.py): one tolerance each."""

from __future__ import annotations

import numpy as np

from a3cqp.v1 import agent_pb2
from services.agents import law
from services.controller.inputs import SIMPLEX_TOLERANCE, agent_output_problem, target_problem

FD_MAX = [20.0, 20.0, 20.0, 5.0, 5.0, 5.0]


def output(axis="z", w=(0.7, 0.1, 0.2), f_d=2.0):
    return agent_pb2.AgentOutput(axis=axis, w1=w[0], w2=w[1], w3=w[2], f_d=f_d, action=[0.0] * 4)


def test_an_agent_output_is_checked_once_with_one_tolerance_each():
    rng = np.random.default_rng(0)
    for w_breve in rng.uniform(-3.0, 3.0, (200, 3)):   # the law's softmax, as the agents send it
        assert agent_output_problem(output(w=law.weights(w_breve)), "z", FD_MAX) is None
    off = 10 * SIMPLEX_TOLERANCE
    assert "simplex" in agent_output_problem(output(w=(0.7, 0.1, 0.2 + off)), "z", FD_MAX)
    assert "simplex" in agent_output_problem(output(w=(1.1, -0.1, 0.0)), "z", FD_MAX)
    assert "outside" in agent_output_problem(output(f_d=-0.5), "z", FD_MAX)
    assert "outside" in agent_output_problem(output(axis="rx", f_d=5.5), "rx", FD_MAX)
    assert agent_output_problem(output(axis="rx", f_d=5.0), "rx", FD_MAX) is None
    assert "key of agent" in agent_output_problem(output(axis="x"), "y", FD_MAX)


def test_a_target_far_from_the_tool_is_refused():
    tcp = np.array([0.4, 0.0, 0.5])
    assert target_problem(tcp + [0.0, 0.0, -0.29], tcp, 0.3) is None
    assert target_problem(tcp + [0.0, 0.0, -0.31], tcp, 0.3) == "target 0.31 m from the tool"
    assert target_problem(tcp + [5.0, 0.0, 0.0], None, 0.3) is None     # the tool not known yet
