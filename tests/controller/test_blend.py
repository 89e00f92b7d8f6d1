"""The weight blend of QP 24 with the weights the agents' law really produces (softmax of eq. 29, never
exactly 0 or 1): each task's effect scales with its weight (the idle-axis terms of stacked_tasks),
and the law's off level is off (weights.task_activation)."""

import numpy as np
import pinocchio as pin
import pytest
import torch
from controller_plant import PinPlant, run, target_of, tcp_pose

from services.agents import law
from services.common.config import load_config
from services.controller.controller import QPController
from services.controller.weights import law_off_level, task_activation

HALF = 3.0  # sigma_w / 2: the law's integrator bound
IK_LAW = law.weights(np.array([HALF, -HALF, -HALF]))  # (0.995, 0.00247, 0.00247)
AC_LAW = law.weights(np.array([-HALF, HALF, -HALF]))
FC_LAW = law.weights(np.array([-HALF, -HALF, HALF]))


def _controller(**over):
    cfg = load_config(overrides={"controller": over}) if over else load_config()
    ctl = QPController(cfg)
    ctl.blender.beta = 0.0  # agents "answered" already: no safe ramp at the start
    return cfg, ctl


def _table(rows: dict) -> np.ndarray:
    """Law weights per local axis: IK on every axis except the ``rows`` given."""
    w = np.tile(IK_LAW, (6, 1))
    for i, row in rows.items():
        w[i] = row
    return w


def test_the_laws_off_level_is_its_softmax_at_the_bounds(cfg):
    assert law_off_level(cfg.agents.sigma_w) == pytest.approx(AC_LAW[0], rel=1e-12)
    assert AC_LAW[0] > 2e-3  # the softmax alone never switches a task off


def test_task_activation_switches_off_exactly_and_keeps_the_simplex():
    off = law_off_level(6.0)
    rng = np.random.default_rng(3)
    w = law.weights(rng.uniform(-HALF, HALF, (2000, 3)))
    a = task_activation(w, off)
    assert (a >= 0.0).all()
    np.testing.assert_allclose(a.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(task_activation(AC_LAW, off), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(task_activation(np.array([0.5, 0.5, 0.0]), off), [0.5, 0.5, 0.0], atol=1e-12)
    # two tasks on: both keep half, the third is off
    both = task_activation(law.weights(np.array([-HALF, HALF, HALF])), off)
    np.testing.assert_allclose(both, [0.0, 0.5, 0.5], atol=1e-12)
    # continuous: a small change of the law's weights moves the activation by a bounded amount
    eps = 1e-6 * rng.standard_normal(w.shape)
    moved = task_activation(np.clip(w + eps - eps.mean(axis=1, keepdims=True), 0, 1), off)
    assert np.abs(moved - a).max() < 1e-4
    # the same on torch (the training environment)
    np.testing.assert_allclose(task_activation(torch.as_tensor(w), off).numpy(), a, rtol=0, atol=1e-15)


@pytest.mark.parametrize("off_is_off", [True, False])
def test_each_task_contributes_its_weight_on_every_axis(off_is_off, rng):
    """One step with random law weights, a pose error, a measured push and a contact: per local axis
    (Lambda^-1 f*) = w2 (Lambda^-1 f_adm) + w3 (Lambda^-1 f_ctc) and (J qdd*) = w1 (xdd_d - Jdot dq), with w
    the weights the controller used (the law's, activated or not)."""
    cfg, ctl = _controller(task_off_share=0.1 if off_is_off else 0.0, friction_cone=False)
    m = ctl.model
    q = np.array(cfg.robot.q_ready) + rng.uniform(-0.05, 0.05, 7)
    dq = rng.uniform(-0.1, 0.1, 7)
    m.update(q, dq)
    x_d = target_of(m.p + [0.004, -0.003, 0.002], pin.exp3(np.array([0.004, 0.0, -0.003])) @ m.R)
    w = law.weights(rng.uniform(-HALF, HALF, (6, 3)))
    fd = rng.uniform(0.0, 4.0, 6)
    f_env = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])  # a small contact (below the wrench limits)
    tau_ext = m.J.T @ np.array([1.0, -1.0, 3.5, 0.05, 0.0, -0.05])  # f_ext: the contact plus a push
    r = ctl.step(q, dq, tau_ext, f_env, x_d, w, fd)
    assert not r.fallback
    used = task_activation(w, 0.1) if off_is_off else w
    np.testing.assert_allclose(r.weights_L, used, atol=1e-12)
    R = m.R

    def local(v):
        return np.concatenate((R.T @ v[:3], R.T @ v[3:]))

    # QP 24b, weighted in the acceleration a wrench gives the tool (Lambda^-1 f): per local axis the
    # wrench's acceleration is the weighted mean of the AC and FC ones; FC's is decoupled from the other
    # axes' contact reaction (only the axis's own (Lambda_L^-1)_ii f_env^L_i stays)
    Li = m.Lam_inv
    D = np.kron(np.eye(2), R)
    Li_L = D.T @ Li @ D
    f_adm, f_ctc = ctl.ac.f_adm, ctl.fc.f_ctc
    fc_target = local(Li @ (f_ctc - f_env)) + np.diag(Li_L) * local(f_env)
    expect = used[:, 1] * local(Li @ f_adm) + used[:, 2] * fc_target
    assert np.abs(m.Lam @ expect).max() > 1.0  # a non-trivial wrench, within the bounds
    assert (np.abs(ctl.fc.f_ctc) < np.asarray(cfg.controller.f_max)).all()
    np.testing.assert_allclose(local(Li @ r.f_star), expect, atol=1e-6 * np.abs(expect).max())
    # QP 24a: the Cartesian acceleration the QP asks for is w1 times the IK target (the JC term of weight
    # eps and the nullspace posture term only bias it by ~eps)
    kp = ctl.ik.kp
    xdd_d = kp * r.e_x_L - 2 * np.sqrt(kp) * r.xdot_L
    b_L = xdd_d - local(m.Jdqd)
    Jqdd_L = local(m.J @ r.qdd_star)
    np.testing.assert_allclose(Jqdd_L, used[:, 0] * b_L, atol=2e-3 * np.abs(b_L).max())


def _push_speed(weights_row, force=6.0, steps=1500, **over):
    """Push along world y with the law's ``weights_row`` on every translational axis: the tool's y
    speed and displacement over the push (the ready pose's tool axes are +-W axes)."""
    cfg, ctl = _controller(**over)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    F = np.array([0.0, force, 0.0, 0.0, 0.0, 0.0])
    w = _table({0: weights_row, 1: weights_row, 2: weights_row})
    rec = run(ctl, plant, steps, target_of(p0, R0), w, force_W=F,
              record=lambda r, pl: (ctl.model.xdot[1], ctl.model.p[1] - p0[1], r.fallback))
    assert not any(fb for *_, fb in rec)
    return cfg, np.array([v for v, _, _ in rec]), np.array([d for _, d, _ in rec])


def test_admittance_with_the_laws_weights_follows_the_hand_at_f_over_cd():
    cfg, v, d = _push_speed(AC_LAW)
    v_ss = 6.0 / cfg.controller.cd_lin
    late = v[500:]  # > 4 time constants Lambda_d / C_d
    assert np.abs(late / v_ss - 1.0).max() < 0.05, (late.min(), late.max(), v_ss)
    assert d[-1] > 0.9 * v_ss * 1.5  # 1.5 s of push


def test_without_the_off_level_the_residual_ik_spring_slows_the_hand():
    """The regularization alone already gives AC the axis, but the law's 0.00247 of IK still pulls back
    by Lambda_d w1 K_p e: the speed falls as the tool leaves x_d (the activation removes it)."""
    cfg, v, d = _push_speed(AC_LAW, task_off_share=0.0)
    v_ss = 6.0 / cfg.controller.cd_lin
    assert 0.7 * v_ss < v[500] < 1.05 * v_ss
    assert v[-1] < v[500]


def test_ik_with_the_laws_weights_holds_against_the_push():
    cfg, v, d = _push_speed(IK_LAW)
    assert abs(d[-1]) < 5e-3  # the IK spring K_p Lambda: a few mm under 6 N
    assert abs(v[-1]) < 1e-3


def test_a_half_half_blend_responds_between_the_pure_tasks():
    """w = (0.5, 0.5, 0): the tool yields more than under IK and settles, unlike under AC."""
    _, _, d_ik = _push_speed(IK_LAW)
    _, v_bl, d_bl = _push_speed(np.array([0.5, 0.5, 0.0]))
    _, _, d_ac = _push_speed(AC_LAW)
    assert d_ik[-1] < 0.8 * d_bl[-1] and 5 * d_bl[-1] < d_ac[-1], (d_ik[-1], d_bl[-1], d_ac[-1])
    assert abs(v_bl[-1]) < 1e-3  # half IK still holds a position


def _press(weights_row, f_d=10.0, depth=0.002, steps=2000, bias_W=None, shear=0.0, **over):
    """The law's ``weights_row`` on the local tool axis z (IK elsewhere) against a spring-damper table
    under the tool (k = 5000 N/m, c = 100 N s/m): the sensed reaction along W z over the run. ``bias_W``:
    a wrench at the tcp that acts on the plant but that no sensor sees (unmodelled friction, a model
    error); ``shear``: a tangential reaction along W x while in contact (sensed, like a disc's friction)."""
    cfg, ctl = _controller(**over)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    z_table, k, c = p0[2] + depth, 5000.0, 100.0  # the tool starts ``depth`` into the table: in contact
    w = _table({2: weights_row})
    fd = np.zeros(6)
    fd[2] = f_d
    x_d = target_of(p0, R0)
    model, data = plant.model, plant.data
    forces = []
    for _ in range(steps):
        J = pin.computeFrameJacobian(model, data, plant.q, ctl.model.tcp_id, pin.LOCAL_WORLD_ALIGNED)
        z = pin.updateFramePlacement(model, data, ctl.model.tcp_id).translation[2]
        vz = (J @ plant.dq)[2]
        f_env = np.zeros(6)
        if z < z_table:
            f_env[2] = max(0.0, k * (z_table - z) - c * vz)
            f_env[0] = shear
        tau_ext = J.T @ f_env
        r = ctl.step(plant.q, plant.dq, tau_ext, f_env, x_d, w, fd)
        plant.step(r.tau, tau_ext if bias_W is None else tau_ext + J.T @ bias_W)
        forces.append(f_env[2])
    assert not r.fallback
    return np.array(forces)


def test_force_control_with_the_laws_weights_regulates_f_d():
    """FC at the law's weights: the contact force is f_d, whatever the IK reference says (x_d lies 2 mm
    inside the table here, so IK alone would press with about Lambda K_p 2 mm)."""
    late = _press(FC_LAW)[-500:]
    assert np.abs(late / 10.0 - 1.0).max() < 0.03, (late.min(), late.max())


def test_the_force_loop_holds_f_d_against_what_the_model_leaves_out():
    """A 3 N push down on the tool that no sensor measures: open loop (eq. 20 alone) the plate feels
    f_d + 3 N; the force loop of FC brings it back to f_d."""
    bias = np.array([0.0, 0.0, -3.0, 0.0, 0.0, 0.0])
    open_loop = _press(FC_LAW, bias_W=bias, fc_ki=0.0)[-500:]
    closed = _press(FC_LAW, bias_W=bias)[-500:]
    assert abs(open_loop.mean() - 13.0) < 0.5, open_loop.mean()
    assert np.abs(closed / 10.0 - 1.0).max() < 0.03, (closed.min(), closed.max())


def test_fc_presses_the_largest_f_d():
    """f_d at its bound (20 N): the wrench f* that presses it (Lambda D a^L, whose component along the
    tool axis is (Lambda_L)_zz (Lambda_L^-1)_zz >= 1 times the contact force, plus lateral terms) stays
    inside the wrench bounds of QP 24b, and the loop has room to correct."""
    f_d = load_config().controller.fd_max[2]
    late = _press(FC_LAW, f_d=f_d)[-500:]
    assert np.abs(late / f_d - 1.0).max() < 0.03, (late.min(), late.max())


def test_fc_is_decoupled_from_the_sensed_tangential_reaction():
    """Open loop (no force loop): an 8 N tangential reaction (a sliding disc's friction) pushes on the
    pressed axis through Lambda^-1's off-diagonal terms, ~0.3 N per N at this pose; FC's target cancels
    that, so the normal force stays f_d."""
    open_loop = _press(FC_LAW, shear=8.0, fc_ki=0.0)[-500:]
    assert abs(open_loop.mean() - 10.0) < 0.2, open_loop.mean()


def test_a_half_half_ik_fc_blend_presses_between():
    """x_d 1 mm inside the table: IK holds it there (k 1 mm = 5 N), FC presses f_d = 20 N."""
    ik, fc, bl = (_press(w, f_d=20.0, depth=0.001)[-500:].mean()
                  for w in (IK_LAW, FC_LAW, np.array([0.5, 0.0, 0.5])))
    assert ik + 1.0 < bl < fc - 1.0, (ik, bl, fc)
