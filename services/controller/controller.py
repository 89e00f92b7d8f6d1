"""The QP controller of paper section III, one call per control period, no bus.

``QPController(cfg).step(q, dq, tau_ext, f_env, x_d, weights_L, f_d_L)`` does, in order:
model update (model.py) -> input sanitizing -> weights, safe blend, eq. 8 (weights.py) -> tasks (tasks.py)
-> QP 24a and 24b (qp.py) with the limits (limits.py) -> torque law eq. 4-7 (+ torque limits).
The task terms are built by ``stacked_tasks.StackedTasks`` (in L where eq. 8 is diagonal, in a few large
products), from the tasks' gains and targets (tasks.py; the IK target x_d in ``self.ik``).

Units: SI (rad, rad/s, m, N, N m). Frames: W = robot base/world; L = origin of W, axes of the tcp frame.
Wrenches [f; m] and twists [v; w] in W are taken at the tcp point with W axes (LOCAL_WORLD_ALIGNED).
``tau_ext`` is the joint torque exerted on the robot by external forces (positive = same sign as the
motor torque), ``f_env`` the wrench the environment exerts on the tool (W axes, at the tcp).
"""

from __future__ import annotations

import math
import time

import numpy as np

from services.controller.limits import (
    FrictionCone,
    JointAccelerationLimit,
    ToolSpeedLimit,
    WrenchLimit,
    scale_into_bounds,
)
from services.controller.model import RobotModel, pose_error, quat_xyzw_to_rot, sensor_wrench_to_world
from services.controller.qp import AccelerationQP, TorqueLimitQP, WrenchQP
from services.controller.stacked_tasks import StackedTasks
from services.controller.step_result import StepResult
from services.controller.tasks import AdmittanceTask, ContactForceTask, IKTask, JointPostureTask, PostureTask
from services.controller.weights import (
    SAFE_WEIGHTS_L,
    WeightBlender,
    activation_level,
    sanitize_fd,
    sanitize_weights,
    task_activation,
    world_weight_diagonals,
)

_sum = np.add.reduce  # ndarray.sum without its Python wrapper


class QPController:
    """The A3CQP controller core: Pinocchio model, four tasks, two PIQP QPs, eq. 4-7 torque law."""

    def __init__(self, cfg):
        c = self.cfg = cfg.controller
        rc = cfg.robot
        self.dt = float(cfg.clock.dt)
        self.model = m = RobotModel(rc, c.lambda_damping)
        n = m.nv
        self.tau_max = np.asarray(rc.tau_max, dtype=float)
        self.kd_fallback = np.asarray(c.fallback_damping, dtype=float)
        q_d = c.q_posture if len(c.q_posture) else rc.q_ready
        self.joint_limit = JointAccelerationLimit(m.q_min + c.q_margin, m.q_max - c.q_margin,
                                                  rc.dq_max, rc.ddq_max, self.dt)
        self.wrench_limit = WrenchLimit(c.f_max)
        self.cone = FrictionCone(c.mu)
        self.ik = IKTask(c.kp, c.ktheta)
        self.jc = JointPostureTask(c.kq, q_d, c.epsilon)
        self.posture = PostureTask(self.jc, c.posture_weight)
        self.ac = AdmittanceTask(c.lambda_d_lin, c.lambda_d_rot, c.cd_lin, c.cd_rot, c.ac_form)
        self.fc = ContactForceTask(c.contact_force, c.fd_default_sign, c.mu if c.fc_friction_aware else None,
                                   c.fc_ki, self.dt, [c.fc_damping_lin] * 3 + [c.fc_damping_rot] * 3,
                                   c.fc_press_walls)
        # the cost terms of QP 24a and 24b, from the tasks' gains and targets
        self.stack = StackedTasks(self.ik, self.jc, self.posture, self.ac, self.fc, c.tikhonov_qdd, n=n)
        m.xdot_out = self.stack.xdot  # the model writes xdot = J dq straight into the stack's row
        kw = dict(max_iter=c.qp_max_iter, eps_abs=c.qp_eps_abs, eps_rel=c.qp_eps_rel,
                  active_set_iter=c.qp_active_set_iter)
        self.qp_a = AccelerationQP(n, **kw)
        self.qp_b_free = WrenchQP(cone=False, **kw)
        self.qp_b_cone = WrenchQP(cone=True, **kw)
        self.qp_b = self.qp_b_free  # the one used last step
        self.qp_tau = TorqueLimitQP(n, **kw)
        self.qp_speed = TorqueLimitQP(n, speed_row=True, **kw)
        self.torque_projections = 0
        self.speed_limit = ToolSpeedLimit(c.tcp_speed_share * rc.tcp_speed_max, c.tcp_brake_acc, self.dt, n)
        self.speed_limits = 0
        for qp in (self.qp_b_free, self.qp_b_cone):
            qp.x_l[:], qp.x_u[:] = self.wrench_limit.bounds()
            qp.c = self.stack.c_b  # StackedTasks writes c of QP 24b there (one of the two is used per step)
        self.qp_b_free.unconstrained = self.stack.wrench_minimizer  # -H^-1 c without a factorization
        for qp in (self.qp_a, self.qp_b_free):  # their bounds change only through set_bounds
            qp.track_bounds = True
        self.blender = WeightBlender(self.dt, c.safe_blend_tau)
        self.off_level = activation_level(cfg)
        self.fd_max = np.asarray(c.fd_max, dtype=float)
        self.fd_default_sign = np.asarray(c.fd_default_sign, dtype=float)
        # state of eq. 6-7 (reference for the current instant), counters
        self._ref_qdd = np.zeros((3, n))  # [q*; dq*; qdd*]: eq. 6-7 advance in one product
        self.ref = self._ref_qdd[:2]  # [q*; dq*] of eq. 6-7
        self.q_star, self.dq_star = self.ref[0], self.ref[1]  # views
        # the step's inputs in one buffer [f_env (6), tau_ext, q, dq, q_d]: one finiteness sum over the first
        # four; its tail is the stack's [q; dq; q_d] of eq. 23
        self._inputs = np.zeros(6 + 4 * n)
        self._in_f_env, self._in_tau_ext = self._inputs[:6], self._inputs[6:6 + n]
        self._in_checked = self._inputs[:6 + 3 * n]
        self._inputs[6 + 3 * n:] = self.stack.meas3[2]
        self.stack.meas3 = self._inputs[6 + n:].reshape(3, n)
        self._meas = self.stack.meas3[:2]  # [q; dq] (row 2 of meas3: q_d of eq. 23)
        dev = c.qstar_max_dev
        self._dev = np.array([[dev], [10.0 * dev]]) * np.ones((1, n))
        self._neg_dev = -self._dev
        self._gains = np.array([c.cp, c.cv])
        dt = self.dt
        self._phi_gam = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt]])  # ref <- [phi gam] [ref; qdd*]
        self._qdd = np.zeros(n)
        self._err = np.zeros((2, n))
        self._err_x, self._err_xL = np.zeros((2, 6)), np.zeros((2, 6))  # J err in W, in L
        self._err_x3, self._err_xL3 = self._err_x.reshape(4, 3), self._err_xL.reshape(4, 3)
        self._ref_next = np.zeros((2, n))
        self._tmp7 = np.zeros(n)
        self._bounds_work = (np.zeros(n), np.zeros(n), np.zeros(6))  # limits.scale_into_bounds
        self._a = np.zeros(n)
        self._a_ext = np.zeros(n)
        self._tau_rest = np.zeros(n)  # tau_ext - J^T f_ext
        self._a_box = np.zeros(n)  # the clipped command before the speed row
        self._f_ope, self._f_ope_L = np.zeros(6), np.zeros(6)
        self._f_ope2, self._f_ope_L2 = self._f_ope.reshape(2, 3), self._f_ope_L.reshape(2, 3)
        self._lo, self._hi = np.zeros(n), np.zeros(n)
        self._lb_prev = self._ub_prev = None  # bounds arrays last copied into QP 24a (fast path: unchanged)
        self._abs_tau = np.zeros(n)
        self._have_ref = False
        self._have_xd = False
        self.fallbacks = 0
        self.power_violations = 0
        self.rejected = 0
        self._tau = np.zeros(n)
        self._last_q = np.asarray(rc.q_ready, dtype=float)
        self._w_state = None  # the blender's weights_L array StackedTasks.set_weights last saw
        self._last_xd = self._last_w = self._last_fd = None  # identity caches of the inputs
        self._w_clean = SAFE_WEIGHTS_L.copy()
        self._fd_clean = np.zeros(6)
        self._status_names: dict = {}
        self._RdRt = np.zeros((3, 3))  # R_d R^T of eq. 10's pose error
        self._RR = np.zeros((3, 3))  # R * R of eq. 8's diagonals

    def reset(self) -> None:
        """Forget the integrated references, the target and the blend (counters are kept)."""
        self._have_ref = False
        self._have_xd = False
        self.blender.reset()
        self.fc.reset()
        self.qp_a.reset()
        self.qp_b_free.reset()
        self.qp_b_cone.reset()

    # ----------------------------------------------------------------------------------------------
    def _set_target(self, x_d) -> None:
        """x_d = (pos3, quat_xyzw4); a non-finite or far-from-unit quaternion is rejected (last kept)."""
        ik = self.ik
        if x_d is not None and x_d is self._last_xd:
            return  # same object as last step (inputs are treated as immutable): already validated
        self._last_xd = x_d
        if x_d is not None:
            pos = np.asarray(x_d[0], dtype=float)
            quat = np.asarray(x_d[1], dtype=float)
            norm = float(np.sqrt(quat @ quat)) if np.isfinite(quat).all() else float("nan")
            if np.isfinite(pos).all() and pos.shape == (3,) and 0.5 < norm < 2.0:
                if abs(norm - 1.0) > 1e-6:
                    self.rejected += 1
                ik.p_d[:] = pos
                ik.R_d[:] = quat_xyzw_to_rot(quat)
                self._have_xd = True
                return
            self.rejected += 1
        if not self._have_xd:  # no valid target yet: hold the current pose
            ik.p_d[:] = self.model.p
            ik.R_d[:] = self.model.R
            self._have_xd = True

    def _fallback_torque(self) -> np.ndarray:
        """Gravity compensation + joint damping, within the torque limits."""
        tau = self.model.gravity() - self.kd_fallback * self.model.dq
        return np.clip(tau, -self.tau_max, self.tau_max)

    def step(self, q, dq, tau_ext, f_env, x_d, weights_L=None, f_d_L=None, fresh: bool = True,
             f_env_in_sensor: bool = False) -> StepResult:
        """One control period.

        q, dq, tau_ext: (7) [rad, rad/s, N m]; f_env: (6) environment wrench on the tool, W axes at the tcp;
        x_d: (pos3 [m], quat_xyzw4) in W, or None (hold the current pose until a valid target comes);
        weights_L: (6x3) rows = local axes, columns = (w1, w2, w3); f_d_L: (6) magnitudes >= 0.
        ``weights_L`` None, or ``fresh`` False (agents stale), blends in the safe weights (IK, f_d = 0).
        Inputs are treated as immutable: the same object as in the last step is not validated again, so
        pass a new array/tuple for a new value. See the module docstring for frames and signs.
        ``f_env_in_sensor``: ``f_env`` is the raw F/T reading in the sensor frame (``state/ft``); it is
        moved to W at the tcp with the pose of this very step."""
        t0 = time.perf_counter_ns()
        q, dq, tau_ext, f_env = self._checked_inputs(q, dq, tau_ext, f_env)
        self.model.update(q, dq)
        self._set_target(x_d)
        w_L, fd_L = self._weights(weights_L, f_d_L, fresh)
        self._vectors(tau_ext, f_env, f_env_in_sensor)
        lb, ub, ok_a = self._solve_a(q, dq)
        ok_b = self._solve_b(fd_L)
        tau, qdd_star, f_star, sat, clipped, slow = self._command(ok_a and ok_b, lb, ub)
        return self._result(t0, tau, qdd_star, f_star, w_L, fd_L, not (ok_a and ok_b), sat, clipped, slow)

    def _checked_inputs(self, q, dq, tau_ext, f_env):
        """The measurements, copied into the step's buffers and checked: a non-finite joint state is
        never fed to the QPs (gravity compensation at the last valid state); a non-finite tau_ext or
        f_env reads 0. Returns (q, dq, tau_ext, f_env), the checked ones."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        meas, te, fe = self._meas, self._in_tau_ext, self._in_f_env
        meas[0] = q
        meas[1] = dq
        te[:] = tau_ext
        fe[:] = f_env
        if math.isfinite(_sum(self._in_checked)):  # one sum over [f_env, tau_ext, q, dq]
            self._last_q = q
        else:
            if not math.isfinite(_sum(meas, axis=None)):
                self.rejected += 1
                q, dq = self._last_q, np.zeros(self.model.nv)
                meas[0] = q
                meas[1] = dq
            else:
                self._last_q = q
            if not (math.isfinite(_sum(te)) and math.isfinite(_sum(fe))):
                self.rejected += 1
                te[:] = 0.0
                fe[:] = 0.0
        return q, dq, te, fe

    def _weights(self, weights_L, f_d_L, fresh: bool):
        """The weights and f_d the step uses (sanitized once per new agent output, the law's "off" made
        off, blended toward the safe ones while the agents are stale), set into the stack."""
        st = self.stack
        if weights_L is not None:
            if weights_L is not self._last_w or f_d_L is not self._last_fd:  # a new agent output
                self._last_w, self._last_fd = weights_L, f_d_L
                self._w_clean, nw = sanitize_weights(weights_L, SAFE_WEIGHTS_L)
                if self.off_level:
                    self._w_clean = task_activation(self._w_clean, self.off_level)
                self._fd_clean, nf = sanitize_fd(f_d_L if f_d_L is not None else np.zeros(6), self.fd_max)
                self.rejected += nw + nf
            weights_L, f_d_L = self._w_clean, self._fd_clean
        blender = self.blender
        w_L, fd_L = blender.step(weights_L, f_d_L, fresh)
        if blender.changed or self._w_state is not w_L:
            self._w_state = w_L
            st.set_weights(w_L)
        return w_L, fd_L

    def _vectors(self, tau_ext, f_env, f_env_in_sensor: bool) -> None:
        """The step's 6-vectors into the stack's rows, in W, then all in L (one product)."""
        m, st, ik = self.model, self.stack, self.ik
        pose_error(ik.p_d, ik.R_d, m.p, m.R, out=st.e_x, work=self._RdRt)  # e_x = x_d (-) x of eq. 10
        st.jdot_qdot[:] = m.Jdqd  # st.xdot is m.xdot itself (the model writes it there)
        np.dot(m.JTpinv, tau_ext, out=st.f_ext)  # f_ext = J^{T+} tau_ext (eq. 12)
        sensor = f_env_in_sensor and m.sensor_to_local is not None
        if f_env_in_sensor and not sensor:  # tool frame not rigid with the tcp: the general transform
            pose = m.tool_pose()
            f_env = sensor_wrench_to_world(f_env, pose.rotation, pose.translation, m.p)
        if not sensor:
            st.f_env[:] = f_env
        st.rotate_in(m.R, m.J, m.Rt)  # VL = D^T V, J_L = D^T J, qdd_d of eq. 23
        if sensor:  # f_env^L straight from the sensor reading (a constant map: same link)
            np.dot(m.sensor_to_local, f_env, out=st.f_env_L)

    def _solve_a(self, q, dq):
        """QP 24a with the joint limits' bounds; returns (lb, ub, solved)."""
        m, qa, jl = self.model, self.qp_a, self.joint_limit
        self.stack.assemble_a(qa.H, qa.c, m.B, m.J, m.Lam)
        lb, ub = jl.bounds(q, dq, self._meas)
        if jl.fast_path:
            if self._lb_prev is not lb or self._ub_prev is not ub:  # the same arrays hold +-ddq_max
                qa.set_bounds(lb, ub)
                self._lb_prev, self._ub_prev = lb, ub
        else:
            qa.set_bounds(lb, ub)
            self._lb_prev = self._ub_prev = None
        return lb, ub, qa.solve()

    def _solve_b(self, fd_L) -> bool:
        """QP 24b; FC's contact state (found while assembling) decides whether the friction cone of
        eq. 9 is imposed. Returns whether it solved."""
        m, fc = self.model, self.fc
        qb = self.qp_b_free
        self.stack.assemble_b(qb.H, m.R, m.Lam, m.Lam_inv, fd_L, m.Rt)  # H into the free QP (copied: cone)
        if self.cfg.friction_cone and fc.in_contact[2] and fc.sign[2] != 0.0:
            qb = self.qp_b_cone
            qb.H[:] = self.qp_b_free.H
            G, h_u = self.cone.update(m.R, True, fc.sign[2])
            qb.G[:] = G
            qb.h_u[:] = h_u
        self.qp_b = qb
        return qb.solve()

    def _command(self, solved: bool, lb, ub):
        """The torque of eq. 4-7 from the QPs' solutions, or the fallback torque if one failed; returns
        (tau, qdd*, f*, torque saturated, acceleration clipped, speed limited)."""
        m, st = self.model, self.stack
        np.subtract(st.f_ext_L, st.f_env_L, out=self._f_ope_L)  # f_ope = f_ext - f_env (eq. 12, the F/T), L
        if not solved:
            self.fallbacks += 1
            tau = self._fallback_torque()
            self._have_ref = False
            return tau, np.zeros(m.nv), np.zeros(6), False, False, False
        qdd_star, f_star = self.qp_a.x, self.qp_b.x
        np.dot(self._f_ope_L2, m.Rt, out=self._f_ope2)  # f_ope in W
        tau, sat, clipped, slow = self._torque(qdd_star, f_star, lb, ub, self._f_ope)
        return tau, qdd_star, f_star, sat, clipped, slow

    def _result(self, t0, tau, qdd_star, f_star, w_L, fd_L, fallback, sat, clipped, slow) -> StepResult:
        """The step's monitoring (Theorem 4's power) and its result, in copies."""
        st, qa, qb, fc = self.stack, self.qp_a, self.qp_b, self.fc
        power = float(np.dot(st.f_ctc_L, st.xdot_L))  # f_ctc^T xdot (rotation invariant: in L)
        if power > self.cfg.power_tol:
            self.power_violations += 1
        names = self._status_names
        sa = names.get(qa.status) or names.setdefault(qa.status, str(qa.status).split(".")[-1])
        sb = names.get(qb.status) or names.setdefault(qb.status, str(qb.status).split(".")[-1])
        return StepResult(
            tau=tau.copy(), qdd_star=qdd_star.copy(), f_star=f_star.copy(),
            e_x_L=st.e_x_L.copy(), f_env_L=st.f_env_L.copy(), f_ope_L=self._f_ope_L.copy(),
            xdot_L=st.xdot_L.copy(), weights_L=w_L.copy(), f_d_L=fd_L.copy(),
            weights_W_diag=world_weight_diagonals(self.model.R, st.wT6, self._RR), f_ctc=fc.f_ctc.copy(),
            power=power, power_violations=self.power_violations,
            solve_us_a=qa.solve_us, solve_us_b=qb.solve_us,
            step_us=(time.perf_counter_ns() - t0) * 1e-3,
            status_a=sa, status_b=sb,
            fallback=fallback, fallbacks=self.fallbacks, safe_share=self.blender.beta,
            dominant=st.dominant.copy(), rejected=self.rejected,
            torque_saturated=sat, accel_clipped=clipped, speed_limited=slow)

    def _reanchor_off_ik(self, err: np.ndarray) -> None:
        """Keep in ``err`` = [q* - q; dq* - dq] (rows) only what eq. 5 corrects: the IK share of the error.

        Eq. 6-7 integrate qdd*, whose Cartesian acceleration is w1 (xdd_d - Jdot dq) per local axis: on the
        axes AC and FC own, q* stays behind the motion the wrench f* drives, and eq. 5 would pull the tool
        back there (a hand-guided tool slowed to 0.8 F / C_d). So err <- J^+ D diag(w1^L) D^T J err, with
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

    def _torque(self, qdd_star, f_star, lb, ub, f_ope) -> tuple[np.ndarray, bool, bool, bool]:
        """Eq. 4: tau = B (qdd* + qdd_pd) + J^T f* + h + g;
        eq. 5: qdd_pd = J^+ w1 J (c_v (dq* - dq) + c_p (q* - q)), J^+ = B^-1 J^T Lambda in place of the
        printed J^T (whose Cartesian effect J J^T w1 J couples a rotation held by IK into a translation in
        AC; see :meth:`_reanchor_off_ik`, which leaves exactly that error in ``err``).

        Eq. 6-7 integrate qdd*: here (q*, dq*) is the reference for the current instant, and after use it is
        advanced by qdd* to the next instant (eq. 6-7 with the index of the sample they describe).
        Joint-limit layer: the robot's acceleration is the commanded one plus
        a_ext = B^-1 (J^T f_ope + tau_ext - J^T f_ext), what the operator's measured push adds (f_ope =
        f_ext - f_env in W, and what of tau_ext no tcp wrench explains); the commanded total
        qdd* + qdd_pd + B^-1 J^T f* is held so that their sum stays within the Del Prete bounds (its part
        that acts on the tool scaled, its nullspace part kept: :func:`limits.scale_into_bounds`): a hand
        pushing a joint toward its limit is resisted. The environment's reaction f_env (the F/T sensor) is
        left out: it stops motion rather than drives it, and fighting it beyond the command's own
        +-ddq_max wedged the peg in its bore (88 of 100 trials instead of 95). Without a push this is
        exactly eq. 4. If the tool tip would then go faster than the bound of
        :class:`~services.controller.limits.ToolSpeedLimit`, the nearest acceleration within the bounds and
        its row is taken (solved exactly); if the torque exceeds +-tau_max, the nearest one within all of
        them, the torque limits too, by a small QP (:class:`TorqueLimitQP`). A speed row that cannot be
        met this period is dropped (the other limits still hold); only if that fails is tau clipped (the
        motors' limits always win).
        """
        m = self.model
        meas = self._meas  # [q; dq], set at the start of the step
        if not self._have_ref:
            self.ref[:] = meas
            self._have_ref = True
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
        a, a_ext, lo, hi = self._a, self._a_ext, self._lo, self._hi
        np.dot(m.BinvJT, f_ope, out=a_ext)
        # ... plus what of tau_ext no wrench at the tcp explains (near a singularity J^T loses directions:
        # f_ext = J^{T+} tau_ext then misses up to several N of a hard push)
        np.dot(m.J.T, self.stack.f_ext, out=self._tau_rest)
        np.subtract(self._in_tau_ext, self._tau_rest, out=self._tau_rest)
        a_ext += m.solve_inertia(self._tau_rest)
        np.subtract(lb, a_ext, out=lo)  # bounds on the commanded part: lb <= a + a_ext <= ub
        np.subtract(ub, a_ext, out=hi)
        np.maximum(qdd, lo, out=a)
        np.minimum(a, hi, out=a)
        clipped = bool(np.count_nonzero(a != qdd))
        if clipped:
            scale_into_bounds(qdd, lo, hi, m.J, m.JTpinv, a, self._bounds_work)
        limit = self.speed_limit
        slow = limit.exceeded(m.xdot, m.J, m.Jdqd, a, a_ext)
        if slow:  # the nearest acceleration within the bounds and the speed row (exact, no QP solver)
            self.speed_limits += 1
            self._a_box[:] = a
            bound = limit.bound(m.xdot, m.J)
            slow = limit.project_box(a, lo, hi, bound)
        tau = self._tau
        np.dot(m.B, a, out=tau)
        tau += m.nle
        np.abs(tau, out=self._abs_tau)
        sat = bool(np.count_nonzero(self._abs_tau > self.tau_max))
        if sat:
            self.torque_projections += 1
            a_cmd = self._a_box if slow else a  # the clipped command, before the speed row met in the box
            qp = self.qp_speed
            ok = slow and qp.project(a_cmd, lo, hi, m.B, m.nle, self.tau_max, limit.row, bound)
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
