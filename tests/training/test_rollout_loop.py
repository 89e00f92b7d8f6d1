"""The fused rollout loop gives what TorchRL's ``EnvBase.rollout`` gives: the same keys, shapes,
dtypes and bits, with the same random numbers drawn, an episode end inside a rollout included."""

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from services.agents.policy import build
from services.common.config import load_config
from training.env import PointMassEnv
from training.rollout_loop import collect, explore, tensordict_policy
from training.trainer import actor_module

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _pair(cfg, n=5):
    torch.manual_seed(11)
    actor, _ = build("law", (16, 16), None, False)
    envs = [PointMassEnv(cfg, n, seed_base=77) for _ in range(2)]
    return actor, envs


def _same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        assert torch.equal(a[key], b[key]), key


@pytest.mark.parametrize("n_steps", [7, 30])
def test_collect_matches_torchrl_rollout(cfg, n_steps):
    actor, (env_a, env_b) = _pair(cfg)
    start_a, start_b = env_a.reset(), env_b.reset()
    for _ in range(1000 // n_steps + 1):              # through an episode end (horizon 1000)
        rng = torch.get_rng_state()
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            ref = env_a.rollout(n_steps, actor_module(actor), tensordict=start_a, auto_reset=False,
                                break_when_any_done=False)
        after_ref = torch.get_rng_state()
        torch.set_rng_state(rng)
        ours, last = collect(env_b, explore(actor), n_steps, start_b)
        assert torch.equal(torch.get_rng_state(), after_ref)
        _same(ref, ours)
        assert env_a.episode == env_b.episode
        start_a = step_mdp(ref[..., -1])
        for key in last.keys():
            assert torch.equal(last[key], start_a[key]), key
        if bool(last["done"].any()):
            start_a, start_b = env_a.reset(), env_b.reset()
        else:
            start_b = last
    assert env_a.episode == 2


def test_tensordict_policy_and_plain_function(cfg):
    actor, (env_a, env_b) = _pair(cfg)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        torch.manual_seed(3)
        a, _ = collect(env_a, tensordict_policy(actor_module(actor), env_a.batch_size), 4, env_a.reset())
        torch.manual_seed(3)
        b, _ = collect(env_b, explore(actor), 4, env_b.reset())
    _same(a, b)
    rule, _ = collect(env_a, lambda s: {"action": torch.ones(s["s"].shape[0], 4)}, 3, env_a.reset())
    assert set(rule.keys()) == {"observation", "critic_obs", "s", "kind", "done", "terminated", "truncated",
                                "action", "next"}
    assert torch.equal(rule["next", "observation"][:, :-1], rule["observation"][:, 1:])
