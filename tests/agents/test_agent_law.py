"""The adaptation law (eq. 26-30): simplex, bounded change per tick, clipping, f_d bounds, and the
same numbers in the agent's AxisAdapter (numpy) and in the training environment (torch)."""

import math

import numpy as np
import pytest
import torch

from services.agents import law
from services.agents.law import AxisAdapter
from services.common.config import load_config
from training.pointmass import DTYPE, PointMassBatch

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def random_actions(n, seed=0, scale=1.5):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 4, generator=g, dtype=DTYPE) * 2 - 1) * scale   # also beyond [-1, 1]


def test_weights_on_simplex_and_bounded_change(cfg):
    p = law.law_params(cfg, "x")
    wb, fd = torch.tensor(p.w_breve0, dtype=DTYPE), torch.tensor(0.0, dtype=DTYPE)
    w_prev = law.weights(wb)
    step = p.sigma_w * p.dt
    for a in random_actions(2000):
        wb_new, fd_new = law.integrate(wb, fd, a, p)
        assert float((wb_new - wb).abs().max()) <= step + 1e-12          # eq. 29a-c rate bound
        assert float(abs(fd_new - fd)) <= p.sigma_f * p.dt + 1e-12
        w = law.weights(wb_new)
        assert float(w.min()) >= 0.0 and float(w.max()) <= 1.0
        assert math.isclose(float(w.sum()), 1.0, abs_tol=1e-12)
        assert float((w - w_prev).abs().max()) <= step                    # softmax is 1-Lipschitz
        assert float(wb_new.abs().max()) <= p.sigma_w / 2 + 1e-12          # clipping of w̆
        assert 0.0 <= float(fd_new) <= p.fd_max                           # eq. 21
        wb, fd, w_prev = wb_new, fd_new, w


def test_saturation_and_clipping(cfg):
    p = law.law_params(cfg, "x")
    wb, fd = torch.zeros(3, dtype=DTYPE), torch.tensor(0.0, dtype=DTYPE)
    for _ in range(500):
        wb, fd = law.integrate(wb, fd, torch.tensor([5.0, -5.0, -1.0, 3.0], dtype=DTYPE), p)
    assert wb.tolist() == [3.0, -3.0, -3.0] and float(fd) == p.fd_max
    w = law.weights(wb)
    assert math.isclose(float(w[0]), math.exp(3) / (math.exp(3) + 2 * math.exp(-3)), rel_tol=1e-12)
    for _ in range(500):
        wb, fd = law.integrate(wb, fd, torch.tensor([-1.0, 1.0, 0.0, -1.0], dtype=DTYPE), p)
    assert float(fd) == 0.0 and wb.tolist() == [-3.0, 3.0, -3.0]


def test_normalize_and_reward(cfg):
    p = law.law_params(cfg, "x")
    s = law.normalize(-0.05, 40.0, -2.0, p)
    assert s.tolist() == pytest.approx([0.5, 1.0, 0.1])
    a1, a2, a3, a4 = p.alpha
    r = law.reward(s, torch.tensor(10.0, dtype=DTYPE), p)
    assert float(r) == pytest.approx(-a1 * 0.5 - a2 * 0.1 + a3 * 1.0 - a4 * 0.5)
    rot = law.law_params(cfg, "rz")
    assert rot.e_max == cfg.agents.e_max_rot and rot.fd_max == cfg.agents.fd_max_rot
    assert rot.scaled_like(p)


def test_agent_law_equals_environment_law(cfg):
    """The same action sequence gives bit-identical weights and f_d in the agent and the env."""
    core = PointMassBatch(cfg, 3)
    core.reset([11, 12, 13])
    adapters = []
    for i in range(3):
        ad = AxisAdapter(cfg, "x", policy=None)
        ad.w_breve, ad.fd = core.w_breve[i].clone(), core.fd[i].clone()
        adapters.append(ad)
    acts = random_actions(3 * 200, seed=3).reshape(200, 3, 4)
    for a in acts:
        core.step(a)
        w = law.weights(core.w_breve)
        for i, ad in enumerate(adapters):
            out = ad.apply(a[i])
            assert (out.w1, out.w2, out.w3, out.fd) == (float(w[i, 0]), float(w[i, 1]),
                                                        float(w[i, 2]), float(core.fd[i]))


def test_adapter_tick_uses_policy_features(cfg):
    seen = []

    def pol(features):
        seen.append(features.copy())
        return np.array([1.0, 0.0, 0.0, 0.5])

    ad = AxisAdapter(cfg, "z", policy=pol, obs_mode="law")
    out = ad.tick((0.2, -5.0, 1.0))
    assert seen[0].shape == (7,) and seen[0][:3].tolist() == pytest.approx([1.0, 0.25, 0.05])
    assert out.fd == pytest.approx(0.5 * cfg.agents.sigma_f * ad.params.dt)
    assert math.isclose(out.w1 + out.w2 + out.w3, 1.0, abs_tol=1e-12)
    ad.reset()
    assert ad.w_breve.tolist() == list(cfg.agents.w_breve0) and float(ad.fd) == cfg.agents.fd0


def test_fig5_rule_corners():
    s = torch.tensor([[0.2, 0.0, 0.8], [0.05, 0.8, 0.0], [0.9, 0.0, 0.0]], dtype=DTYPE)
    a = law.fig5_rule(s)
    assert a[0, 1] > 0 and a[1, 2] > 0 and a[1, 3] > 0 and a[2, 0] > 0


def test_numpy_and_torch_backends_agree_bit_for_bit(cfg):
    """Every function of the law gives the same float64 bits on numpy (agents) and torch (training)."""
    p = law.law_params(cfg, "x")
    g = np.random.default_rng(5)
    e, fe, fo = g.normal(0, 0.1, 500), g.normal(0, 30, 500), g.normal(0, 30, 500)
    wb, fd, a = g.uniform(-3, 3, (500, 3)), g.uniform(0, 25, 500), g.uniform(-1.5, 1.5, (500, 4))
    T = lambda x: torch.as_tensor(x, dtype=DTYPE)  # noqa: E731
    s_np, s_t = law.normalize(e, fe, fo, p), law.normalize(T(e), T(fe), T(fo), p)
    pairs = [(s_np, s_t), (law.weights(wb), law.weights(T(wb))),
             (law.reward(s_np, fd, p), law.reward(s_t, T(fd), p)),
             (law.actor_features(s_np, wb, fd, p), law.actor_features(s_t, T(wb), T(fd), p)),
             (law.actor_features(s_np, wb, fd, p, "axis", kind=wb[:, 0] > 0),
              law.actor_features(s_t, T(wb), T(fd), p, "axis", kind=T(wb[:, 0] > 0))),
             (law.fig5_rule(s_np), law.fig5_rule(s_t))]
    pairs += list(zip(law.integrate(wb, fd, a, p), law.integrate(T(wb), T(fd), T(a), p), strict=True))
    for got_np, got_t in pairs:
        assert isinstance(got_np, np.ndarray) and isinstance(got_t, torch.Tensor)
        assert np.array_equal(got_np, got_t.numpy())


def test_the_axis_features_tell_each_agent_whether_fc_presses_along_its_axis(cfg):
    """The "axis" features: s̃ and 1.0 on the axis of ``controller.fd_default_sign`` (the tool's z),
    0.0 on the five others; the agent's adapter adds its own axis's kind."""
    assert [law.axis_kind(cfg, a) for a in law.AXES] == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    seen = []
    for axis in ("z", "x"):
        ad = law.AxisAdapter(cfg, axis, lambda f: seen.append(f.copy()) or np.zeros(4), obs_mode="axis")
        ad.tick((0.01, -5.0, 0.0))
    assert [f[3] for f in seen] == [1.0, 0.0]
    assert np.array_equal(seen[0][:3], law.normalize(0.01, -5.0, 0.0, law.law_params(cfg, "z")))
    with pytest.raises(ValueError, match="axis's kind"):
        law.actor_features(np.zeros(3), np.zeros(3), 0.0, law.law_params(cfg, "x"), "axis")
