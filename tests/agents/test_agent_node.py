"""Six agents over Zenoh: every observation answered in lockstep, garbage survived, policy swaps;
the agents run without torch in their processes."""

import threading
from pathlib import Path

import torch
from stack_helpers import REPO

from a3cqp.v1 import agent_pb2, health_pb2
from services.agents.law import law_params
from services.agents.policy import load_checkpoint
from services.agents.policy_bus import to_message
from services.common.bus import Bus
from services.common.keys import AXES


def observation(step, episode=1):
    # along z a contact of 16 N (s̃_env 0.8: the Fig. 5 contact region) with the tool 1 cm off
    msg = agent_pb2.AgentObservation(e_x=[0.01] * 6, f_env=[0.0, 0.0, 16.0, 0, 0, 0], f_ope=[0.0] * 6,
                                     xdot=[0.0] * 6, episode=episode)
    msg.stamp.step = step
    return msg


class Answers:
    def __init__(self):
        self.items: list[agent_pb2.AgentOutput] = []
        self.cond = threading.Condition()

    def __call__(self, msg, _key):
        with self.cond:
            self.items.append(msg)
            self.cond.notify_all()

    def wait_for(self, predicate, timeout=30):
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self.items), timeout)


def test_six_agents_answer_every_observation_and_survive_garbage(stack_cfg, router, services):
    agents = [services.start(["agent", "--axis", axis], router) for axis in AXES]
    with Bus("test-controller", stack_cfg, health=False) as bus:
        answers = Answers()
        bus.subscribe("a3cqp/panda/agent/*/out", agent_pb2.AgentOutput, answers)
        alive = set()
        all_alive = threading.Event()

        def on_alive(name, up):
            if up and name.startswith("agent-"):
                alive.add(name)
                if len(alive) == 6:
                    all_alive.set()

        bus.watch_alive(on_alive)
        assert all_alive.wait(120), [a.output[-500:] for a in agents]
        for a in agents:    # the runtime policy is numpy: a restarted agent does not pay torch's import
            maps = Path(f"/proc/{a.proc.pid}/maps").read_text()
            assert "libtorch" not in maps and "libc10" not in maps, f"{a.args} loaded torch"
        obs_pub = bus.publisher(bus.keys.agent_obs)
        garbage = [b"\xff\x00\x13", agent_pb2.AgentObservation(e_x=[0.0] * 5).SerializeToString(),
                   observation(5).SerializeToString().replace(b"\x00", b"\xff")]
        policy_pub = bus.publisher(bus.keys.policy)
        for step in range(0, 200, 10):  # lockstep: the next observation once all six answered
            for payload in garbage:
                obs_pub.put_bytes(payload)
            policy_pub.put_bytes(b"not a policy")
            for _ in range(150):  # re-sent until answered: a new publisher's first samples may be lost
                obs_pub.put(observation(step))
                if answers.wait_for(lambda items, s=step: {m.axis for m in items if m.stamp.step == s}
                                    == set(AXES), timeout=0.2):
                    break
            else:
                raise AssertionError(f"not all agents answered step {step}")
        for msg in answers.items:
            assert abs(msg.w1 + msg.w2 + msg.w3 - 1.0) < 1e-9 and 0.0 <= msg.f_d <= 20.0
        z = [m for m in answers.items if m.axis == "z"]
        assert z[-1].w3 > z[0].w3, "contact along z without operator: FC must grow"
        # A stale observation is not acted on: the last output is held and flagged.
        obs_pub.put(observation(100))
        assert answers.wait_for(lambda items: any(m.held for m in items))
        got = threading.Event()
        bus.subscribe(bus.keys.health("agent-z"), health_pb2.Health,
                      lambda m, _k: m.rejected >= 20 and got.set())
        assert got.wait(30), "rejected samples were not counted in health"
    assert all(a.proc.poll() is None for a in agents)


def test_policy_hot_swap_and_refusal(stack_cfg, router, services):
    trained = REPO / "training" / "policies" / "default.npz"     # a trainer's actor, as it publishes
    services.start(["agent", "--axis", "x", "--policy", str(trained)], router).wait_for_line("policy", 120)
    cfg = stack_cfg
    actor = load_checkpoint(trained, law_params(cfg, "x"))[0]
    with Bus("test-trainer", cfg, health=False) as bus:
        answers = Answers()
        bus.subscribe(bus.keys.agent_out("x"), agent_pb2.AgentOutput, answers)
        obs_pub = bus.publisher(bus.keys.agent_obs)
        policy_pub = bus.publisher(bus.keys.policy)
        base = actor.version
        bad = to_message(actor, base + 5, law_params(cfg, "x"))
        bad.tensors[0].data[0] += 1.0  # corrupt: the hash no longer matches
        with torch.no_grad():
            for p in actor.parameters():
                p.mul_(0.5)
        good = to_message(actor, base + 1, law_params(cfg, "x"))
        step = 0

        def ask(step):
            """Observation ``step`` until answered (a new publisher's first samples may be lost)."""
            for _ in range(150):
                obs_pub.put(observation(step))
                if answers.wait_for(lambda items: any(m.stamp.step == step for m in items), timeout=0.2):
                    return [m for m in answers.items if m.stamp.step == step][-1]
            raise AssertionError(f"the agent never answered observation {step}")

        for msg, version in ((bad, base), (good, base + 1)):
            # Until the answer shows the expected version (the swap is asynchronous; the policy is
            # re-sent, a repeat of an already loaded version is refused as not newer).
            while True:
                policy_pub.put(msg)
                step += 10
                last = ask(step)
                if last.policy_version == version and (version == base + 1 or step > 300) or step > 3000:
                    break
            assert last.policy_version == version
