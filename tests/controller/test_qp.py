"""The two PIQP QPs and the fallback path."""

import numpy as np
import piqp

from services.controller.controller import QPController
from services.controller.qp import AccelerationQP, WrenchQP


def test_box_qp_matches_the_closed_form(rng):
    qp = AccelerationQP(7)
    qp.closed_form = False  # PIQP itself (the shortcut: test_closed_form_shortcut_matches_piqp)
    A = rng.normal(size=(7, 7))
    qp.H[:] = A @ A.T + np.eye(7)
    qp.c[:] = rng.normal(size=7)
    assert qp.solve()
    np.testing.assert_allclose(qp.x, np.linalg.solve(qp.H, -qp.c), atol=1e-6)
    # update (warm solver) with an active bound
    qp.x_u[:] = 0.0
    qp.x_l[:] = -np.inf
    qp.c[:] = -10.0 * np.ones(7) - 100 * qp.H.sum(axis=1)
    assert qp.solve()
    assert (qp.x <= 1e-7).all()
    assert qp.iterations > 0


def test_wrench_qp_friction_cone():
    qp = WrenchQP()
    qp.H[:] = np.eye(6)
    qp.c[:] = -np.array([5.0, 0.0, 2.0, 0.0, 0.0, 0.0])  # wants f = (5, 0, 2): outside the cone mu = 0.5
    qp.x_l[:], qp.x_u[:] = -20.0, 20.0
    qp.G[:] = 0.0
    qp.G[:, :3] = [[1, 0, -0.5], [-1, 0, -0.5], [0, 1, -0.5], [0, -1, -0.5]]
    qp.h_u[:] = 0.0
    assert qp.solve()
    fx, fz = qp.x[0], qp.x[2]
    assert abs(fx) <= 0.5 * fz + 1e-6


def test_infeasible_qp_reports_failure_and_recovers():
    qp = AccelerationQP(7)
    qp.H[:] = np.eye(7)
    qp.x_l[:] = 1.0
    qp.x_u[:] = -1.0  # empty box
    assert not qp.solve()
    assert qp.status != piqp.PIQP_SOLVED and qp.failures == 1
    qp.x_l[:], qp.x_u[:] = -1.0, 1.0
    assert qp.solve()


def test_controller_falls_back_to_gravity_compensation_and_damping(cfg):
    ctl = QPController(cfg)
    q = np.array(cfg.robot.q_ready)
    dq = np.full(7, 0.2)
    ctl.step(q, dq, np.zeros(7), np.zeros(6), None)
    ctl.qp_a.solve = lambda: False  # force a failed solve of 24a
    r = ctl.step(q, dq, np.zeros(7), np.zeros(6), None)
    assert r.fallback and r.fallbacks == 1
    expected = ctl.model.gravity() - np.asarray(cfg.controller.fallback_damping) * dq
    np.testing.assert_allclose(r.tau, expected)
    assert np.isfinite(r.tau).all()


def test_contact_force_sign_convention(cfg):
    """f_ctc presses against the sensed contact: opposite to the environment's reaction, per local axis;
    below the contact threshold the last direction is kept (initially +z, the tool axis)."""
    from services.controller.tasks import ContactForceTask

    fc = ContactForceTask(2.0, cfg.controller.fd_default_sign)
    f_d_L, xdot_L = np.array([5.0, 5.0, 5.0, 0.0, 0.0, 0.0]), np.zeros(6)
    fc.update_local(np.zeros(6), f_d_L, xdot_L)
    np.testing.assert_allclose(fc.f_ctc_L, [0, 0, 5, 0, 0, 0])  # no contact yet: along the tool only
    # reactions on x (-) and y (+); z below threshold
    fc.update_local(np.array([-3.0, 4.0, -1.0, 0.0, 0.0, 0.0]), f_d_L, xdot_L)
    np.testing.assert_allclose(fc.f_ctc_L, [5, -5, 5, 0, 0, 0])
    fc.update_local(np.zeros(6), f_d_L, xdot_L)  # contact lost: directions kept
    np.testing.assert_allclose(fc.f_ctc_L, [5, -5, 5, 0, 0, 0])
    # pulled forward along the tool axis (wall friction)
    fc.update_local(np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0]), f_d_L, xdot_L)
    np.testing.assert_allclose(fc.f_ctc_L, [5, -5, 5, 0, 0, 0])  # the tool still presses forward


def test_closed_form_shortcut_matches_piqp(rng):
    """A box QP whose unconstrained minimizer is feasible is solved without PIQP, to PIQP's x; with an
    active bound PIQP solves it."""
    qp, ref = AccelerationQP(7), AccelerationQP(7)
    ref.closed_form = False
    for active in (False, True):
        A = rng.normal(size=(7, 7))
        H = A @ A.T + np.eye(7)
        c = -10.0 * H.sum(axis=1) if active else 0.1 * rng.normal(size=7)  # active: minimizer x = 10
        for p in (qp, ref):
            p.H[:], p.c[:] = H, c
            p.x_l[:], p.x_u[:] = -1.0, 1.0
        assert qp.solve() and ref.solve()
        assert (qp.iterations > 0) == active and ref.iterations > 0
        np.testing.assert_allclose(qp.x, ref.x, atol=1e-5)
    qp.x_l[:] = np.nan  # a NaN bound: never taken as satisfied
    qp.c[:] = 0.0
    qp.solve()
    assert qp.iterations > 0 or not np.isfinite(qp.x).all()


def test_active_set_steps_match_piqp(rng):
    """Box QPs shaped like 24a (J^T W J, nearly singular in the nullspace, + a small identity), solved in
    warm-started sequences by the active-set steps and by PIQP itself: the same minimizer (the objective
    never worse than PIQP's beyond rounding, the same bounds active), PIQP rarely needed, few steps per
    solve (a control step changes the problem less than these do: 1 step on ~97 % of them)."""
    qp, ref = AccelerationQP(7), AccelerationQP(7, eps_abs=1e-10, eps_rel=1e-10)
    ref.closed_form = False
    steps, held_solves = [], 0
    for _ in range(150):
        J = rng.normal(size=(6, 7))
        c = rng.normal(size=7) * 10.0 ** rng.uniform(0, 2)
        bound = rng.uniform(1.0, 20.0, 7)
        for _ in range(5):  # a slowly changing problem, as from one control step to the next
            J = J + 0.01 * rng.normal(size=(6, 7))
            c = c + rng.normal(size=7)
            H = J.T @ np.diag(rng.uniform(0.0, 1.0, 6)) @ J + 1e-4 * np.eye(7)
            for p in (qp, ref):
                p.H[:], p.c[:] = H, c
                p.x_l[:], p.x_u[:] = -bound, bound
            piqp_before = qp.piqp_solves
            assert qp.solve() and ref.solve()
            assert (qp.x >= -bound).all() and (qp.x <= bound).all()
            f, f_ref = (0.5 * x @ H @ x + c @ x for x in (qp.x, ref.x))
            assert f <= f_ref + 1e-9 * (1.0 + abs(f_ref))
            at_bound = np.abs(np.abs(ref.x) - bound) < 1e-6
            np.testing.assert_allclose(qp.x[at_bound], ref.x[at_bound], atol=1e-5)
            if qp.piqp_solves == piqp_before:  # solved without PIQP
                steps.append(qp.iterations)
                held_solves += qp.iterations > 0
    assert len(steps) >= 0.95 * 750 and held_solves > 500  # PIQP rarely needed; bounds active on most
    assert np.mean(steps) < 4.0


def test_active_set_steps_hold_a_pinned_variable(rng):
    """lb = ub (a joint that must brake at the maximum): held there whichever way the cost pulls, no PIQP."""
    qp = AccelerationQP(7)
    A = rng.normal(size=(7, 7))
    qp.H[:] = A @ A.T + np.eye(7)
    qp.x_l[:], qp.x_u[:] = -1.0, 1.0
    qp.x_l[2] = qp.x_u[2] = 0.5
    for sign in (1.0, -1.0, 1.0):  # the cost pulls joint 2 up, down, up again (warm sets of both kinds)
        qp.c[:] = -sign * 100.0 * qp.H[:, 2]
        assert qp.solve() and qp.piqp_solves == 0
        assert qp.x[2] == 0.5 and (np.abs(qp.x) <= 1.0).all()
    qp.x_l[2], qp.x_u[2] = -1.0, 1.0  # unpinned: the warm set holds it at both bounds, which no longer fits
    qp.c[:] = -qp.H @ np.full(7, 0.1)  # minimizer 0.1 everywhere, inside the box
    assert qp.solve()
    np.testing.assert_allclose(qp.x, 0.1, atol=1e-9)
