"""Bad input on every key an agent subscribes to (``agent/obs``, ``train/policy``), in
process: the node's real handlers on an isolated bus.  Every sample is received or rejected (and
counted in health), the agent answers the next good observation, with weights on the simplex and
``f_d`` within its bound, and a refused policy leaves the one in use."""

from __future__ import annotations

import numpy as np
import pytest
from bad_input import Capture, counts, inject_accounted, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st
from stack_helpers import REPO

from a3cqp.v1 import agent_pb2, train_pb2
from services.agents.law import law_params
from services.agents.node import AgentNode, load_actor
from services.agents.policy_bus import to_message
from services.common.clock import STALE_RESYNC
from services.common.config import load_config

AXIS = "z"


class Agent:
    def __init__(self, cfg):
        self.cfg = cfg
        self.law = law_params(cfg, AXIS)
        actor = load_actor(REPO / cfg.agents.policy, self.law, AXIS)  # as `a3cqp agent`
        self.bus = isolated_bus(cfg, f"agent-{AXIS}")
        self.node = AgentNode(cfg, self.bus, AXIS, actor, self.law)
        self.out = self.node.pub = Capture()
        self.k = 0

    def obs(self, step=None):
        msg = agent_pb2.AgentObservation(e_x=[0.0, 0.0, 0.01, 0, 0, 0], f_env=[0.0, 0.0, -4.0, 0, 0, 0],
                                         f_ope=[0.0] * 6, xdot=[0.0] * 6, episode=1)
        msg.stamp.step = self.k + 5 if step is None else step  # the next good one (k + 10) is newer
        return msg

    def policy(self):
        return to_message(self.node.actor, self.node.actor.version + 1, self.law)

    def tick(self, fresh: bool = True) -> agent_pb2.AgentOutput:
        """One good observation; returns the answer, checked (``fresh``: acted on, not held)."""
        self.k += 10
        self.bus.inject(self.bus.keys.agent_obs, self.obs(self.k).SerializeToString())
        out = self.out.last
        assert out is not None and out.stamp.step == self.k, "the agent stopped answering"
        assert not (fresh and out.held), "the agent holds its output"
        w = np.array([out.w1, out.w2, out.w3])
        assert np.all(w >= 0.0) and abs(w.sum() - 1.0) < 1e-9, w
        assert 0.0 <= out.f_d <= self.cfg.agents.fd_max and np.all(np.abs(out.action) <= 1.0)
        return out


@pytest.fixture(scope="module")
def agent():
    agent = Agent(load_config())
    agent.tick()
    yield agent
    agent.bus.close()


KEYS = {"agent_obs": (agent_pb2.AgentObservation, Agent.obs),
        "policy": (train_pb2.PolicyParameters, Agent.policy)}


@pytest.mark.parametrize("name", list(KEYS))
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_bad_samples_are_counted_and_the_agent_answers_on(agent, name, data):
    cls, valid = KEYS[name]
    key = getattr(agent.bus.keys, name)
    before = counts(agent.bus, key)
    version = agent.node.actor.version
    inject_accounted(data, agent.bus, key, cls, valid(agent))
    if name == "policy" and agent.node.actor.version == version:
        assert agent.bus.counters.get(f"rejected/{key}") > before[1], "a policy not taken must be counted"
    for _ in range(STALE_RESYNC - 1):  # after a bogus future step: held, then resynchronized
        agent.tick(fresh=False)
    agent.tick()


def test_a_bogus_future_observation_does_not_freeze_the_agent(agent):
    """One far-future observation is answered; the real, older ones are then held (stale) until
    STALE_RESYNC in a row show the stream went back: the agent starts afresh and acts again."""
    agent.bus.inject(agent.bus.keys.agent_obs, agent.obs(agent.k + 10**12).SerializeToString())
    held = agent.bus.counters.get("held")
    for _ in range(STALE_RESYNC - 1):
        agent.k += 10
        agent.bus.inject(agent.bus.keys.agent_obs, agent.obs(agent.k).SerializeToString())
        assert agent.out.last.held
    assert agent.bus.counters.get("held") == held + STALE_RESYNC - 1
    agent.tick()
    assert agent.bus.counters.get("resyncs") >= 1
