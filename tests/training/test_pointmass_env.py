"""The point mass of eq. 35: batched = scalar, and the physics against hand-integrated cases."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from services.agents import law
from services.common.config import load_config
from training.env import PointMassEnv, PointMassGym
from training.evaluate import baseline, evaluate, heldout_seeds
from training.pointmass import DTYPE, PointMassBatch

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_batched_equals_scalar(cfg):
    seeds = [101, 202, 303]
    env = PointMassEnv(cfg, 3, seeds_fn=lambda ep: seeds)
    gyms = [PointMassGym(cfg) for _ in seeds]
    td = env.reset()
    obs = [g.reset(seed=s)[0] for g, s in zip(gyms, seeds, strict=True)]
    assert np.array_equal(td["observation"].numpy(), np.stack(obs))
    g = torch.Generator().manual_seed(0)
    for k in range(env.core.horizon):
        a = torch.rand(3, 4, generator=g, dtype=DTYPE) * 2 - 1
        out = env.step(TensorDict({**td.to_dict(), "action": a}, batch_size=[3]))["next"]
        for i, gy in enumerate(gyms):
            o, r, term, trunc, _ = gy.step(a[i].numpy())
            assert np.array_equal(o, out["observation"][i].numpy()), (k, i)
            assert r == float(out["reward"][i, 0])
            assert trunc == bool(out["truncated"][i, 0]) and not term
        td = out
    assert bool(td["done"].all())


def _still(cfg, x0=0.0, xd=0.0, xw=1.0, kw=5000.0, wb=(0.0, 0.0, 0.0), fd=0.0, press=1.0):
    """One point mass in a hand-made situation that never changes segment (``press``: FC's
    direction, 1 along a pressing axis)."""
    c = PointMassBatch(cfg, 1)
    c.reset([0])
    c.seg_len = c.horizon = 10**9
    c.x, c.v = torch.tensor([x0], dtype=DTYPE), torch.zeros(1, dtype=DTYPE)
    c.xd, c.xw, c.kw = (torch.tensor([v], dtype=DTYPE) for v in (xd, xw, kw))
    c.hand_on = torch.zeros(1, dtype=torch.bool)
    c.w_breve, c.fd = torch.tensor([wb], dtype=DTYPE), torch.tensor([fd], dtype=DTYPE)
    c.press = torch.tensor([press], dtype=DTYPE)
    return c


def _gains(cfg):
    """Λ, K_p, K_v, Λ_d, C_d of the point mass: its mass, the controller's gains."""
    c = cfg.controller
    return cfg.training.mass, c.kp, 2 * c.kp ** 0.5, c.lambda_d_lin, c.cd_lin


def _activation(c, w_breve):
    """The weights point mass ``c`` applies: the law's softmax through the controller's activation."""
    return c.activation(law.weights(w_breve))[0].tolist()


def _hand_integrate(cfg, w, fd, xd, x, f_const, steps):
    """The per-axis loop of eq. 35 in plain Python floats, free space, constant external force."""
    dt = cfg.clock.dt
    m, kp, kv, lam_d, c_d = _gains(cfg)
    v = 0.0
    for _ in range(steps):
        f = f_const
        u = (w[0] * m * (kp * (xd - x) - kv * v) + w[1] * (m / lam_d - 1) * f
             - w[1] * (m / lam_d) * c_d * v + w[2] * fd)
        v += dt * (f + u) / m
        x += dt * v
    return x, v


HOLD = torch.zeros(1, 4, dtype=DTYPE)


def test_ik_only_converges(cfg):
    c = _still(cfg, x0=0.0, xd=0.05, wb=(3.0, -3.0, -3.0))
    for _ in range(200):
        c.step(HOLD)
    w = _activation(c, c.w_breve)
    x_ref, _ = _hand_integrate(cfg, w, 0.0, 0.05, 0.0, 0.0, 2000)
    assert abs(float(c.x[0]) - x_ref) < 1e-12
    assert abs(float(c.x[0]) - 0.05) < 1e-3 and abs(float(c.v[0])) < 1e-2


def test_ac_only_complies_with_constant_force(cfg):
    f = 5.0
    c = _still(cfg, wb=(-3.0, 3.0, -3.0))
    c.push = torch.full((1,), f, dtype=DTYPE)        # the wall is 1 m away: f_env = 0
    for _ in range(100):
        c.step(HOLD)
    w = _activation(c, c.w_breve)
    x_ref, v_ref = _hand_integrate(cfg, w, 0.0, 0.0, 0.0, f, 1000)
    assert abs(float(c.x[0]) - x_ref) < 1e-12
    m, _, _, lam_d, c_d = _gains(cfg)
    assert w == [0.0, 1.0, 0.0]                                     # the law's off level is off
    v_term = f * (1 + w[1] * (m / lam_d - 1)) / (w[1] * (m / lam_d) * c_d)   # = f / C_d
    assert v_term == pytest.approx(f / c_d, rel=1e-12)
    assert v_ref == pytest.approx(v_term, rel=0.01) and float(c.x[0]) > 0.8 * v_term   # 1 s of push
    ik = _still(cfg, wb=(3.0, -3.0, -3.0))
    ik.push = c.push
    for _ in range(100):
        ik.step(HOLD)
    assert float(ik.x[0]) < 0.01            # the stiff robot fights the same force


def test_fc_only_presses_with_fd(cfg):
    fd, kw, xw = 10.0, 5000.0, 0.01
    c = _still(cfg, xw=xw, kw=kw, wb=(-3.0, -3.0, 3.0), fd=fd)
    for _ in range(300):
        c.step(HOLD)
    w = _activation(c, c.w_breve)
    x = float(c.x[0])
    m, kp, _, lam_d, _ = _gains(cfg)
    gain = 1 + w[1] * (m / lam_d - 1)                                  # static balance of eq. 35
    expected = (w[2] * fd - w[0] * m * kp * x) / gain
    assert float(-c.f_env[0]) == pytest.approx(expected, rel=1e-3)
    assert float(-c.f_env[0]) == pytest.approx(fd, rel=0.05) and x > xw


def test_fc_holds_zero_force_along_an_axis_it_does_not_press(cfg):
    """An axis of the other kind (``training.p_pressing_axis``): FC gives neither f_d nor its
    damping, as the controller along the axes whose ``fd_default_sign`` is 0; the mass drifts
    under a push instead of pressing, and reaches the wall without pressing it with f_d."""
    c = _still(cfg, xw=0.01, kw=5000.0, wb=(-3.0, -3.0, 3.0), fd=10.0, press=0.0)
    for _ in range(300):
        c.step(HOLD)
    assert float(c.x[0]) == pytest.approx(0.0, abs=1e-6) and float(c.f_env[0]) == 0.0   # not pressed
    c.push, c.xw = torch.tensor([5.0], dtype=DTYPE), torch.tensor([1.0], dtype=DTYPE)
    v = []
    for _ in range(20):
        c.step(HOLD)
        v.append(float(c.v[0]))
    assert v[-1] > v[0] > 0.0                                  # undamped: it speeds up under the push
    walls = load_config(overrides={"controller": {"fc_press_walls": True}})
    latched = PointMassBatch(walls, 64)
    latched.reset(list(range(64)))
    assert latched._latch.any() and not latched._latch[latched._press == 1.0].any()


def test_episodes_are_of_both_axis_kinds(cfg):
    c = PointMassBatch(cfg, 200)
    c.reset(list(range(200)))
    share = float((c.press == 1.0).double().mean())
    assert abs(share - cfg.training.p_pressing_axis) < 0.1 and set(c.press.tolist()) == {0.0, 1.0}


def test_rule_beats_baselines(cfg):
    seeds = heldout_seeds(cfg, 16)
    res = {n: evaluate(cfg, baseline(n), seeds)["mean"] for n in ("rule", "ik", "zero")}
    assert res["rule"] > res["ik"] + 100 and res["rule"] > res["zero"] + 100, res


def test_state_reads_as_tensors_that_keep_their_values(cfg):
    """The state lives in numpy arrays read as torch tensors on their memory: a step replaces the
    arrays, so what was read before it is unchanged; a tensor written in is read back."""
    c = PointMassBatch(cfg, 2)
    c.reset([5, 6])
    x, s = c.x, c.s
    x0, s0 = x.clone(), s.clone()
    for _ in range(5):
        c.step(torch.ones(2, 4, dtype=torch.float32))
    assert x.dtype == DTYPE and c.seg_type.dtype == torch.long and c.hand_on.dtype == torch.bool
    assert torch.equal(x, x0) and torch.equal(s, s0) and not torch.equal(c.x, x0)
    c.xd = torch.tensor([0.25, -0.5], dtype=DTYPE)
    assert c.xd.tolist() == [0.25, -0.5]


def _seed_with(cfg, *types) -> int:
    """A scenario seed whose first segments are of ``types``."""
    from training.scenario import N_UNIFORMS, draw_scenario, segment_type
    tc = cfg.training

    def first(seed):
        u = draw_scenario(seed, tc.segments)
        return tuple(int(segment_type(u[4 + k * N_UNIFORMS], tc.p_free, tc.p_contact, tc.p_contact_operator))
                     for k in range(len(types)))
    return next(s for s in range(10_000) if first(s) == types)


def test_contact_operator_segment_grabs_the_pressing_tool_and_pulls_it_off():
    """Under the Fig. 5 rule: the tool reaches the wall and presses (no hand yet); the hand grabs
    it where it is (the hand's spring starts unstretched), then pulls it off the wall; on release
    x_d is the taught position.  The target 2 mm behind the wall (the deepest of
    ``training.contact_depth``): IK's spring touches it with over 1 N, so that the rule's FC presses."""
    from training.scenario import CONTACT_OPERATOR
    cfg = load_config(overrides={"training": {"contact_depth": [0.002, 0.002]}})
    c = PointMassBatch(cfg, 1)
    c.reset([_seed_with(cfg, CONTACT_OPERATOR)])
    assert int(c.seg_type[0]) == CONTACT_OPERATOR and bool(c.hand_on[0])
    t0, t_end, dt = float(c.hand_t0[0]), float(c.hand_end[0]), c.p.dt
    assert cfg.training.grab_s[0] <= t0 <= cfg.training.grab_s[1] and t_end < c.seg_len * dt
    rows = []
    while c.t < c.seg_len - 1:
        c.step(law.fig5_rule(c.s))
        rows.append((c.t * dt, float(c.f_env[0]), float(c.f_ope[0]), float(c.x[0]), float(c.xd[0]),
                     float(c.xw[0])))
    before = [r for r in rows if t0 - 0.2 <= r[0] < t0]
    assert all(r[1] < -1.0 and r[2] == 0.0 for r in before)              # pressing, no hand
    at_grab = next(r for r in rows if r[0] >= t0)                          # taken where it is: no
    tc = cfg.training                                                      # spring force, the ramp's damping
    assert at_grab[2] == pytest.approx(tc.hand_c * float(c.hand_d[0]) / tc.hand_ramp_s, abs=1.0)
    pulled = [r for r in rows if t0 + 0.5 <= r[0] < t_end]                 # off the wall, moved
    assert all(r[1] == 0.0 and r[3] < r[5] for r in pulled)               # by the hand away from it
    assert pulled[-1][3] < at_grab[3] + 0.5 * float(c.hand_d[0])
    released = next(r for r in rows if r[0] >= t_end)
    assert released[2] == 0.0 and released[4] == pytest.approx(released[3], abs=1e-3)


def test_a_segment_mix_over_one_is_refused(cfg):
    bad = load_config(overrides={"training": {"p_free": 0.5, "p_contact": 0.4, "p_contact_operator": 0.2}})
    with pytest.raises(ValueError, match="p_contact_operator"):
        PointMassBatch(bad, 1)


def test_a_free_segment_that_begins_in_contact_retreats_from_the_wall(cfg):
    """Contact, then free: the wall stays where it is and x_d jumps off it (a large error while
    pressing); IK takes the mass off the wall."""
    from training.evaluate import IK_ACTION
    from training.scenario import CONTACT, FREE
    c = PointMassBatch(cfg, 1)
    c.reset([_seed_with(cfg, CONTACT, FREE)])
    fc = torch.tensor([[-1.0, -1.0, 1.0, 1.0]], dtype=DTYPE)
    while c.t < c.seg_len - 1:
        c.step(fc)
    assert float(c.f_env[0]) < -1.0                                     # pressing at the segment's end
    wall, k = float(c.xw[0]), float(c.kw[0])
    c.step(fc)                                                          # the free segment begins
    assert int(c.seg_type[0]) == FREE and (float(c.xw[0]), float(c.kw[0])) == (wall, k)
    jump = float(c.x[0]) - float(c.xd[0])
    assert cfg.training.retreat_jump[0] <= jump <= cfg.training.retreat_jump[1]
    assert float(c.f_env[0]) < -1.0 and float(c.s[0, 0]) >= 0.6         # contact with a large error
    for _ in range(100):
        c.step(torch.tensor([IK_ACTION], dtype=DTYPE))
    assert float(c.f_env[0]) == 0.0 and float(c.x[0]) < wall
