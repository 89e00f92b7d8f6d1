"""The numpy point mass (training.numpy_env) against the batched torch one, step by step."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict

from services.agents import law
from services.common.config import load_config
from training import numpy_env, pointmass
from training.env import PointMassEnv
from training.numpy_env import PointMassNumpyEnv
from training.pointmass import DTYPE
from training.scenario import SEGMENT_TYPES

torch.set_num_threads(1)

SEEDS = [101, 202, 303, 404, 505, 606]
TOL = 1e-9          # float64 throughout: only exp's last bit may differ


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _compare(cfg, seeds, act, obs_mode="law", episodes=1):
    """Run the batched env and one numpy env per seed with the actions ``act(k, td)`` [N, 4]."""
    n = len(seeds)
    env = PointMassEnv(cfg, n, obs_mode, seeds_fn=lambda ep: [s + 7 * ep for s in seeds])
    nps = [PointMassNumpyEnv(cfg, obs_mode) for _ in seeds]
    types = set()
    for ep in range(episodes):
        td = env.reset()
        for i, e in enumerate(nps):
            o, info = e.reset(seed=seeds[i] + 7 * ep)
            assert info["scenario_seed"] == seeds[i] + 7 * ep
            assert o.dtype == np.float64 and o.shape == td["observation"][i].shape
            np.testing.assert_allclose(o, td["observation"][i].numpy(), rtol=0, atol=TOL)
        for k in range(env.core.horizon):
            types.update(env.core.seg_type.tolist())
            a = act(k, td)
            out = env.step(TensorDict({**td.to_dict(), "action": a}, batch_size=[n]))["next"]
            for i, e in enumerate(nps):
                o, r, term, trunc, _ = e.step(a[i].numpy())
                np.testing.assert_allclose(o, out["observation"][i].numpy(), rtol=0, atol=TOL,
                                           err_msg=f"episode {ep} step {k} env {i}")
                assert abs(r - float(out["reward"][i, 0])) <= TOL, (ep, k, i)
                assert term == bool(out["terminated"][i, 0]) and trunc == bool(out["truncated"][i, 0])
                assert abs(e.x - float(env.core.x[i])) <= TOL and abs(e.fd - float(env.core.fd[i])) <= TOL
            td = out
        assert bool(td["truncated"].all())
    return types


def test_same_trajectory_for_the_same_actions(cfg):
    g = torch.Generator().manual_seed(0)
    actions = torch.rand(1000, len(SEEDS), 4, generator=g, dtype=DTYPE) * 3 - 1.5   # some clipped

    types = _compare(cfg, SEEDS, lambda k, td: actions[k], episodes=2)
    assert types == set(SEGMENT_TYPES)


def test_same_trajectory_under_the_fig5_rule(cfg):
    """Bang-bang weights: the integrators at their bounds, real contact and hand-guided segments."""
    types = _compare(cfg, SEEDS, lambda k, td: law.fig5_rule(td["s"]), episodes=2)
    assert types == set(SEGMENT_TYPES)


@pytest.mark.parametrize("obs_mode", ["paper", "axis"])
def test_other_observations_and_fixed_init(cfg, obs_mode):
    fixed = load_config(overrides={"training": {"random_init": False}})
    g = torch.Generator().manual_seed(1)
    actions = torch.rand(1000, 2, 4, generator=g, dtype=DTYPE) * 2 - 1
    _compare(fixed, SEEDS[:2], lambda k, td: actions[k], obs_mode=obs_mode)   # 101: a non-pressing
                                                                              # axis, 202: the pressing one


def test_scenario_draw_is_the_batched_one(cfg):
    assert np.array_equal(numpy_env.draw_scenario(12345, 4), pointmass.draw_scenario(12345, 4))
    e = PointMassNumpyEnv(cfg)
    assert (e.seg_len, e.horizon) == (pointmass.PointMassBatch(cfg, 1).seg_len,
                                      pointmass.PointMassBatch(cfg, 1).horizon)


def test_unseeded_resets_follow_the_seeded_generator(cfg):
    a, b = PointMassNumpyEnv(cfg), PointMassNumpyEnv(cfg)
    a.reset(seed=3)
    b.reset(seed=3)
    sa = [a.reset()[1]["scenario_seed"] for _ in range(3)]
    assert sa == [b.reset()[1]["scenario_seed"] for _ in range(3)] and len(set(sa)) == 3


def test_gymnasium_check_env(cfg):
    check_env(PointMassNumpyEnv(cfg), skip_render_check=True)
    check_env(PointMassNumpyEnv(cfg, "paper"), skip_render_check=True)
    check_env(PointMassNumpyEnv(cfg, "axis"), skip_render_check=True)


def test_no_torch_import():
    code = ("import sys; from training.numpy_env import PointMassNumpyEnv as E; e = E(); e.reset(seed=0); "
            "e.step(e.action_space.sample()); assert 'torch' not in sys.modules, 'torch imported'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60,
                   cwd=Path(__file__).resolve().parents[2])
