"""The torque law of eq. 4-7: the joint torque from the QPs' solutions (qdd*, f*).

It keeps the reference state (q*, dq*) that eq. 6-7 integrate and eq. 5 feeds back, and brings the
command within the limits after the QPs: the robot's acceleration within the box of QP 24a's limits
(:func:`~services.controller.limits.scale_into_bounds`), the command's rows (the tool speed limit,
:func:`~services.controller.limits.project_into_box_and_row`) and the torque limits
(:class:`~services.controller.qp.TorqueLimitQP`).
"""

from __future__ import annotations

import numpy as np

from services.controller.limit_interface import LimitContext, LimitSet
from services.controller.limits import project_into_box_and_row, scale_into_bounds
from services.controller.qp import TorqueLimitQP


class TorqueLaw:
    """Eq. 4-7 with the reference state and the layers after the QPs (see :meth:`torque`).

    ``c``: the controller's config; ``meas``: the step's [q; dq] buffer and ``tau_ext`` its measured
    joint torque (both filled by the controller before :meth:`torque`); ``stack``: the fused tasks
    (f_ext of eq. 12, the IK share w1 of eq. 5); ``qp_kw``: the settings of the torque-limit QPs."""

    def __init__(self, c, model, stack, dt: float, tau_max, meas, tau_ext, qp_kw: dict):
        n = model.nv
        self.model, self.stack, self.tau_max = model, stack, tau_max
        self._meas, self._tau_ext = meas, tau_ext
        self.qp_tau = TorqueLimitQP(n, **qp_kw)
        self.qp_speed = TorqueLimitQP(n, speed_row=True, **qp_kw)
        self.torque_projections = 0  # steps whose torque needed the torque limits
        self.speed_limits = 0  # steps where a row of the command's limits bound
        # state of eq. 6-7 (reference for the current instant)
        self._ref_qdd = np.zeros((3, n))  # [q*; dq*; qdd*]: eq. 6-7 advance in one product
        self.ref = self._ref_qdd[:2]  # [q*; dq*] of eq. 6-7
        self.q_star, self.dq_star = self.ref[0], self.ref[1]  # views
        self.have_ref = False
        dev = c.qstar_max_dev
        self._dev = np.array([[dev], [10.0 * dev]]) * np.ones((1, n))
        self._neg_dev = -self._dev
        self._gains = np.array([c.cp, c.cv])
        self._phi_gam = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt]])  # ref <- [phi gam] [ref; qdd*]
        self._qdd = np.zeros(n)
        self._err = np.zeros((2, n))
        self._err_x, self._err_xL = np.zeros((2, 6)), np.zeros((2, 6))  # J err in W, in L
        self._err_x3, self._err_xL3 = self._err_x.reshape(4, 3), self._err_xL.reshape(4, 3)
        self._ref_next = np.zeros((2, n))
        self._tmp7 = np.zeros(n)
        self._bounds_work = (np.zeros(n), np.zeros(n), np.zeros(6))  # limits.scale_into_bounds
        self.a = np.zeros(n)  # the command after the box (the command's limits read it: LimitContext.a)
        self.a_ext = np.zeros(n)  # what the operator's push adds (LimitContext.a_ext)
        self._tau_rest = np.zeros(n)  # tau_ext - J^T f_ext
        self._a_box = np.zeros(n)  # the clipped command before the speed row
        self._lo, self._hi = np.zeros(n), np.zeros(n)
        self._abs_tau = np.zeros(n)
        self._tau = np.zeros(n)

    def reset(self) -> None:
        """Forget the reference: the next :meth:`torque` starts it at the measured state."""
        self.have_ref = False

    def _reanchor_off_ik(self, err: np.ndarray) -> None:
        """Keep in ``err`` = [q* - q; dq* - dq] (rows) only what eq. 5 corrects: the IK share of the error.

        Eq. 6-7 integrate qdd*, whose Cartesian acceleration is w1 (xdd_d - Jdot dq) per local axis: on the
        axes AC and FC own, q* stays behind the motion the wrench f* drives, and eq. 5 would pull the tool
        back there (docs/controller.md, section 3). So err <- J^+ D diag(w1^L) D^T J err, with
        J^+ = B^-1 J^T Lambda the dynamically consistent inverse of J (eq. 12): the reference is
        re-anchored to the measured state along the other axes, in proportion to their share, and in the
        nullspace of J, where eq. 5's weight w1 J is zero anyway (left in, the clamp below would turn a
        nullspace drift into a Cartesian pull). Where w1 = 1 on every axis, only the metric changes."""
        m, st = self.model, self.stack
        C = self._err_x  # rows (J err)^T, then in L, scaled, back in W
        np.dot(err, m.J.T, out=C)
        np.dot(self._err_x3, m.R, out=self._err_xL3)
        self._err_xL *= st.w1_row
        np.dot(self._err_xL3, m.Rt, out=self._err_x3)
        np.dot(C, m.JTpinv, out=err)

    def torque(self, qdd_star, f_star, lb, ub, f_ope, command_limits: LimitSet,
               ctx: LimitContext) -> tuple[np.ndarray, bool, bool, bool]:
        """Eq. 4: tau = B (qdd* + qdd_pd) + J^T f* + h + g;
        eq. 5: qdd_pd = J^+ w1 J (c_v (dq* - dq) + c_p (q* - q)), J^+ = B^-1 J^T Lambda in place of the
        printed J^T (whose Cartesian effect J J^T w1 J couples a rotation held by IK into a translation in
        AC; see :meth:`_reanchor_off_ik`, which leaves exactly that error in ``err``).

        Eq. 6-7 integrate qdd*: here (q*, dq*) is the reference for the current instant, and after use it is
        advanced by qdd* to the next instant (eq. 6-7 with the index of the sample they describe).
        Joint-limit layer: the robot's acceleration is the commanded one plus
        a_ext = B^-1 (J^T f_ope + tau_ext - J^T f_ext), what the operator's measured push adds (f_ope =
        f_ext - f_env in W, and what of tau_ext no tcp wrench explains); the commanded total
        qdd* + qdd_pd + B^-1 J^T f* is held so that their sum stays within [lb, ub], the box of QP 24a's
        limits (the Del Prete bounds; its part that acts on the tool scaled, its nullspace part kept:
        :func:`~services.controller.limits.scale_into_bounds`): a hand pushing a joint toward its limit is
        resisted. The environment's reaction f_env (the F/T sensor) is left out: it stops motion rather
        than drives it (docs/controller.md, section 8). Without a push this is exactly eq. 4. If a limit of
        ``command_limits`` then gives a row (the tool tip would go faster than the bound of
        :class:`~services.controller.limits.ToolSpeedLimit`), the nearest acceleration within the bounds
        and the row is taken (solved exactly); if the torque exceeds +-tau_max, the nearest one within all
        of them, the torque limits too, by a small QP (:class:`TorqueLimitQP`). A speed row that cannot be
        met this period is dropped (the other limits still hold); only if that fails is tau clipped (the
        motors' limits always win).
        """
        m = self.model
        meas = self._meas  # [q; dq], set at the start of the step
        if not self.have_ref:
            self.ref[:] = meas
            self.have_ref = True
        err = self._err  # [q* - q; dq* - dq], clamped to +-qstar_max_dev (x10 for velocity)
        np.subtract(self.ref, meas, out=err)
        self._reanchor_off_ik(err)
        np.maximum(err, self._neg_dev, out=err)
        np.minimum(err, self._dev, out=err)
        np.add(meas, err, out=self.ref)
        qdd, tmp = self._qdd, self._tmp7
        np.dot(self._gains, err, out=qdd)  # eq. 5: J^+ w1 J (c_p (q*-q) + c_v (dq*-dq)), err re-anchored
        qdd += qdd_star
        np.dot(m.BinvJT, f_star, out=tmp)
        qdd += tmp
        a, a_ext, lo, hi = self.a, self.a_ext, self._lo, self._hi
        np.dot(m.BinvJT, f_ope, out=a_ext)
        # ... plus what of tau_ext no wrench at the tcp explains (near a singularity J^T loses directions:
        # f_ext = J^{T+} tau_ext then misses up to several N of a hard push)
        np.dot(m.J.T, self.stack.f_ext, out=self._tau_rest)
        np.subtract(self._tau_ext, self._tau_rest, out=self._tau_rest)
        a_ext += m.solve_inertia(self._tau_rest)
        np.subtract(lb, a_ext, out=lo)  # bounds on the commanded part: lb <= a + a_ext <= ub
        np.subtract(ub, a_ext, out=hi)
        np.maximum(qdd, lo, out=a)
        np.minimum(a, hi, out=a)
        clipped = bool(np.count_nonzero(a != qdd))
        if clipped:
            scale_into_bounds(qdd, lo, hi, m.J, m.JTpinv, a, self._bounds_work)
        rows = command_limits  # the tool speed limit: a row where a would make the tool too fast
        rows.evaluate(ctx)
        slow = rows.has_rows
        if slow:  # the nearest acceleration within the bounds and the row (exact, no QP solver)
            self.speed_limits += 1
            self._a_box[:] = a
            row, bound = rows.G[0], float(rows.h[0])
            slow = project_into_box_and_row(a, lo, hi, row, bound)
        tau = self._tau
        np.dot(m.B, a, out=tau)
        tau += m.nle
        np.abs(tau, out=self._abs_tau)
        sat = bool(np.count_nonzero(self._abs_tau > self.tau_max))
        if sat:
            self.torque_projections += 1
            a_cmd = self._a_box if slow else a  # the clipped command, before the speed row met in the box
            qp = self.qp_speed
            ok = slow and qp.project(a_cmd, lo, hi, m.B, m.nle, self.tau_max, row, bound)
            if not ok:  # no speed row, or not reachable within the torques: the other limits still hold
                slow, qp = False, self.qp_tau
                ok = qp.project(a_cmd, lo, hi, m.B, m.nle, self.tau_max)
            if ok:
                np.dot(m.B, qp.x, out=tau)
                tau += m.nle
            np.maximum(tau, -self.tau_max, out=tau)
            np.minimum(tau, self.tau_max, out=tau)
        # advance the reference to the next instant, eq. 6-7: ref <- phi ref + gam qdd*
        self._ref_qdd[2] = qdd_star
        np.dot(self._phi_gam, self._ref_qdd, out=self._ref_next)  # (np.dot into ref would overlap its input)
        self.ref[:] = self._ref_next
        return tau, sat, clipped, slow
