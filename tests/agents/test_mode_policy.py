"""The mode policy: three full-rate actions of eq. 29 chosen by linear scores; stored, loaded and
run by a real agent process like the trained actor, without torch."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from a3cqp.v1 import agent_pb2
from services.agents.law import law_params
from services.agents.mode_policy import MODE_ACTIONS, ModePolicy, batched_modes, save_mode_policy
from services.agents.policy_bus import from_message, to_message
from services.agents.policy_format import PolicyError
from services.agents.runtime_policy import load_runtime_policy
from services.common.bus import Bus
from services.common.config import load_config

CFG = load_config()
LAW = law_params(CFG, "z")


def contact_policy() -> ModePolicy:
    """FC where the contact's s_env is above 0.5, else IK (features: s_e, s_env, s_ope, w, f_d)."""
    weight = np.zeros((3, 7))
    weight[2, 1] = 1.0
    return ModePolicy("law", weight, np.array([0.0, -9.0, -0.5]))


def test_all_zero_is_always_ik_and_the_best_score_wins():
    zero = ModePolicy.from_vector(np.zeros(24))
    features = np.random.default_rng(0).random((50, 7))
    assert (zero.act(features) == MODE_ACTIONS[0]).all()
    policy = contact_policy()
    assert policy.act([0.0, 0.8, 0.0, 1 / 3, 1 / 3, 1 / 3, 0.0]).tolist() == [-1.0, -1.0, 1.0, 1.0]
    assert policy.act([0.9, 0.0, 0.0, 1 / 3, 1 / 3, 1 / 3, 0.0]).tolist() == [1.0, -1.0, -1.0, -1.0]
    thetas = np.stack([zero.vector(), policy.vector()])
    rows = np.array([[0.0, 0.8, 0.0, 0.3, 0.3, 0.4, 0.0]] * 2)
    assert batched_modes(thetas, rows).tolist() == [0, 2]


def test_stored_loaded_and_sent_like_any_policy(tmp_path):
    path = tmp_path / "modes.npz"
    save_mode_policy(path, contact_policy(), LAW, version=7)
    loaded, _law, ckpt = load_runtime_policy(path, LAW)
    assert isinstance(loaded, ModePolicy) and loaded.version == 7 and ckpt["kind"] == "modes"
    assert np.array_equal(loaded.vector(), contact_policy().vector())
    again = from_message(to_message(loaded, 8, LAW), loaded, LAW)
    assert again.version == 8 and np.array_equal(again.vector(), loaded.vector())
    damaged = dict(np.load(path))
    damaged["actor/scores.bias"] = np.array([0.0, 1.0, 2.0])
    np.savez(tmp_path / "edited.npz", **damaged)
    with pytest.raises(PolicyError, match="hash"):
        load_runtime_policy(tmp_path / "edited.npz", LAW)
    with pytest.raises(PolicyError, match="parameters"):
        ModePolicy.from_vector(np.zeros(23))


def test_an_agent_process_runs_a_mode_policy_without_torch(tmp_path, stack_cfg, router, services):
    path = tmp_path / "modes.npz"
    save_mode_policy(path, contact_policy(), law_params(CFG, "x"))
    agent = services.start(["agent", "--axis", "z", "--policy", str(path)], router)
    agent.wait_for_line("policy", timeout=120)
    answers, got = [], threading.Condition()

    def on_answer(msg, _key):
        with got:
            answers.append(msg)
            got.notify_all()

    with Bus("test-controller", stack_cfg, health=False) as bus:
        bus.subscribe(bus.keys.agent_out("z"), agent_pb2.AgentOutput, on_answer)
        pub = bus.publisher(bus.keys.agent_obs)
        assert pub.wait_matched(30)
        for step in range(0, 100, 10):   # 16 N of contact along z (s_env 0.8): FC
            msg = agent_pb2.AgentObservation(e_x=[0.0] * 6, f_env=[0.0, 0.0, 16.0, 0, 0, 0],
                                             f_ope=[0.0] * 6, xdot=[0.0] * 6, episode=1)
            msg.stamp.step = step
            with got:
                pub.put(msg)
                assert got.wait_for(lambda s=step: any(a.stamp.step == s for a in answers), 10)
    assert list(answers[-1].action) == [-1.0, -1.0, 1.0, 1.0]
    assert answers[-1].w3 > answers[0].w3 and answers[-1].f_d > answers[0].f_d
    maps = Path(f"/proc/{agent.proc.pid}/maps").read_text()
    assert "libtorch" not in maps and "libc10" not in maps
