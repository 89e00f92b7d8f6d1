"""The QP controller of paper section III, one call per control period, no bus.

``QPController(cfg).step(q, dq, tau_ext, f_env, x_d, weights_L, f_d_L)`` does, in order:
model update (model.py) -> weights (checked where they enter: inputs.py), safe blend, eq. 8
(weights.py) -> tasks (tasks.py) -> QP 24a and 24b (qp.py) within the limits (limits.py, one
interface: limit_interface.py) -> torque law eq. 4-7 (+ the command's limits, torque limits).
The task terms are built by ``stacked_tasks.StackedTasks`` (in L where eq. 8 is diagonal, in a few large
products), from the tasks' gains and targets (tasks.py; the IK target x_d in ``self.ik``).

Units: SI (rad, rad/s, m, N, N m). Frames: W = robot base/world; L = origin of W, axes of the tcp frame.
Wrenches [f; m] and twists [v; w] in W are taken at the tcp point with W axes (LOCAL_WORLD_ALIGNED).
``tau_ext`` is the joint torque exerted on the robot by external forces (positive = same sign as the
motor torque), ``f_env`` the wrench the environment exerts on the tool (W axes, at the tcp).
"""

from __future__ import annotations

import time

import numpy as np

from services.controller.config import FUSED_TASKS
from services.controller.cost_tasks import ACCELERATION, WRENCH, StepState, assemble, build_tasks
from services.controller.limit_interface import COMMAND, QP_ACCELERATION, QP_WRENCH, LimitContext, LimitSet
from services.controller.limits import FrictionCone, JointAccelerationLimit, ToolSpeedLimit, WrenchLimit
from services.controller.model import RobotModel, pose_error, quat_xyzw_to_rot, sensor_wrench_to_world
from services.controller.qp import AccelerationQP, WrenchQP
from services.controller.stacked_tasks import StackedTasks
from services.controller.step_result import StepResult
from services.controller.tasks import AdmittanceTask, ContactForceTask, IKTask, JointPostureTask, PostureTask
from services.controller.torque_law import TorqueLaw
from services.controller.weights import (
    SAFE_WEIGHTS_L,
    WeightBlender,
    activation_level,
    task_activation,
    world_weight_diagonals,
)


def require_fused_tasks(c) -> None:
    """The fused step (Python or compiled) sums the tasks of FUSED_TASKS: other task lists need
    ``controller.backend: python`` (``c``: the controller's config)."""
    if (tuple(c.tasks_a), tuple(c.tasks_b)) != FUSED_TASKS:
        fused = ", ".join(FUSED_TASKS[0] + FUSED_TASKS[1])
        raise ValueError(f"controller.tasks_a / tasks_b name other tasks than the fused step sums "
                         f"({fused}): set controller.backend: python")


def make_controller(cfg):
    """The controller ``controller.backend`` names: the compiled step
    (:class:`~services.controller.compiled.CompiledController`, "compiled") or the Python one
    (:class:`QPController`, "fused" or "python"). Both take the same inputs and return the same
    :class:`~services.controller.step_result.StepResult`."""
    if cfg.controller.backend == "compiled":
        from services.controller.compiled import CompiledController

        return CompiledController(cfg)
    return QPController(cfg)


class QPController:
    """The A3CQP controller core: Pinocchio model, four tasks, two PIQP QPs, eq. 4-7 torque law.
    The Python step: backend "python" assembles QP 24 from the task classes, any other from the fused
    sums (the reference of the compiled step, which :func:`make_controller` gives for "compiled")."""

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
                                   c.fc_press_walls, c.fc_ki_max_speed, c.fc_guard_speed, c.fc_guard_damping)
        # the cost terms of QP 24a and 24b, from the tasks' gains and targets
        self.stack = StackedTasks(self.ik, self.jc, self.posture, self.ac, self.fc, c.tikhonov_qdd, n=n)
        # backend "python": QP 24 assembled from the task classes instead (cost_tasks.py)
        self.tasks_a = build_tasks(c.tasks_a, self, ACCELERATION) if c.backend == "python" else None
        self.tasks_b = build_tasks(c.tasks_b, self, WRENCH) if c.backend == "python" else None
        if c.backend != "python":
            require_fused_tasks(c)
        m.xdot_out = self.stack.xdot  # the model writes xdot = J dq straight into the stack's row
        self._qp_kw = kw = dict(max_iter=c.qp_max_iter, eps_abs=c.qp_eps_abs, eps_rel=c.qp_eps_rel,
                                active_set_iter=c.qp_active_set_iter)
        self.qp_a = AccelerationQP(n, **kw)
        self.qp_b_free = WrenchQP(cone=False, **kw)
        self.qp_b_rows = None  # QP 24b with its limits' rows (``_set_limits``)
        self.qp_b = self.qp_b_free  # the one used last step
        self.speed_limit = ToolSpeedLimit(c.tcp_speed_share * rc.tcp_speed_max, c.tcp_brake_acc, self.dt, n)
        self.qp_b_free.c = self.stack.c_b  # StackedTasks writes c of QP 24b there
        if self.tasks_b is None:  # -H^-1 c without a factorization (H = Lambda^-2 of the fused sums)
            self.qp_b_free.unconstrained = self.stack.wrench_minimizer
        for qp in (self.qp_a, self.qp_b_free):  # their bounds change only through set_bounds
            qp.track_bounds = True
        self.blender = WeightBlender(self.dt, c.safe_blend_tau)
        self.off_level = activation_level(cfg)
        # the step's inputs in one buffer [f_env (6), tau_ext, q, dq, q_d]; its tail is the stack's
        # [q; dq; q_d] of eq. 23
        self._inputs = np.zeros(6 + 4 * n)
        self._in_f_env, self._in_tau_ext = self._inputs[:6], self._inputs[6:6 + n]
        self._inputs[6 + 3 * n:] = self.stack.meas3[2]
        self.stack.meas3 = self._inputs[6 + n:].reshape(3, n)
        self._meas = self.stack.meas3[:2]  # [q; dq] (row 2 of meas3: q_d of eq. 23)
        self.torque_law = law = TorqueLaw(c, m, self.stack, self.dt, self.tau_max, self._meas,
                                          self._in_tau_ext, kw)  # eq. 4-7, its reference state of eq. 6-7
        self._f_ope, self._f_ope_L = np.zeros(6), np.zeros(6)
        self._f_ope2, self._f_ope_L2 = self._f_ope.reshape(2, 3), self._f_ope_L.reshape(2, 3)
        self._have_xd = False
        self.fallbacks = 0
        self.power_violations = 0
        self._w_state = None  # the blender's weights_L array StackedTasks.set_weights last saw
        self._last_xd = self._last_w = self._last_fd = None  # identity caches of the inputs
        self._w_active = SAFE_WEIGHTS_L.copy()  # the last agent output, the law's "off" made off
        self._fd_active = np.zeros(6)
        self._status_names: dict = {}
        self._RdRt = np.zeros((3, 3))  # R_d R^T of eq. 10's pose error
        self._RR = np.zeros((3, 3))  # R * R of eq. 8's diagonals
        self.limit_ctx = LimitContext(m, self._meas, law.a, law.a_ext)
        self._set_limits([self.joint_limit, self.wrench_limit, *([self.cone] if c.friction_cone else []),
                          self.speed_limit])

    def add_limit(self, limit) -> None:
        """One more safety limit (a :class:`~.limit_interface.Limit`), from the next step on."""
        self._set_limits([*self.limits, limit])

    def _set_limits(self, limits) -> None:
        """The safety limits, one list; per stage a LimitSet, and QP 24b with rows sized to its limits'."""
        n, stages = self.model.nv, (QP_ACCELERATION, QP_WRENCH, COMMAND)
        for limit in limits:
            if limit.stage not in stages:
                raise ValueError(f"{type(limit).__name__}: unknown stage {limit.stage!r}")
        self.limits = list(limits)

        def of(stage):
            return [limit for limit in self.limits if limit.stage == stage]

        self.limits_a = LimitSet(QP_ACCELERATION, of(QP_ACCELERATION), n, max_rows=0)  # a box-only QP
        self.limits_b = LimitSet(QP_WRENCH, of(QP_WRENCH), 6)
        self.limits_command = LimitSet(COMMAND, of(COMMAND), n, max_rows=1, box=False)
        rows = self.limits_b.n_rows
        self.qp_b_rows = qb = WrenchQP(rows=rows, **self._qp_kw) if rows else None
        if qb is not None:
            qb.c = self.stack.c_b

    def reset(self) -> None:
        """Forget the integrated references, the target and the blend (counters are kept)."""
        self.torque_law.reset()
        self._have_xd = False
        self.blender.reset()
        self.fc.reset()
        self.qp_a.reset()
        self.qp_b_free.reset()
        if self.qp_b_rows is not None:
            self.qp_b_rows.reset()

    # ----------------------------------------------------------------------------------------------
    def _set_target(self, x_d) -> None:
        """x_d = (pos3, quat_xyzw4), a unit quaternion (normalized here), or None: the last one."""
        ik = self.ik
        if x_d is not None and x_d is self._last_xd:
            return  # same object as last step (inputs are treated as immutable): already set
        self._last_xd = x_d
        if x_d is not None:
            ik.p_d[:] = x_d[0]
            ik.R_d[:] = quat_xyzw_to_rot(x_d[1])
            self._have_xd = True
            return
        if not self._have_xd:  # no valid target yet: hold the current pose
            ik.p_d[:] = self.model.p
            ik.R_d[:] = self.model.R
            self._have_xd = True

    def step_state(self) -> StepState:
        """This step's :class:`~services.controller.cost_tasks.StepState` (after the model update and
        :meth:`_vectors`; FC's wrench is that of the last :meth:`ContactForceTask.update_local`)."""
        st = self.stack
        return StepState.of(self.model, st.e_x, self.jc.qdd_d, st.f_ext, st.f_env_L, self.fc.f_ctc_L,
                            self._w_state)

    def _task_state(self, fd_L) -> StepState:
        """Backend "python": FC's contact state of this step, then the one state both QPs' tasks read."""
        self.stack.update_contact(self.model.Rt, fd_L)
        return self.step_state()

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
        The inputs are valid (:mod:`services.controller.inputs`: the nodes check them once, where they
        enter, and keep the last good value): finite, the weights' rows on the simplex, f_d in
        [0, controller.fd_max], a unit quaternion. They are treated as immutable: the same object as in
        the last step is not processed again, so pass a new array/tuple for a new value. See the module
        docstring for frames and signs.
        ``f_env_in_sensor``: ``f_env`` is the raw F/T reading in the sensor frame (``state/ft``); it is
        moved to W at the tcp with the pose of this very step."""
        t0 = time.perf_counter_ns()
        q, dq, tau_ext, f_env = self._copy_inputs(q, dq, tau_ext, f_env)
        self.model.update(q, dq)
        self._set_target(x_d)
        w_L, fd_L = self._weights(weights_L, f_d_L, fresh)
        self._vectors(tau_ext, f_env, f_env_in_sensor)
        state = None if self.tasks_a is None else self._task_state(fd_L)
        lb, ub, ok_a = self._solve_a(state)
        ok_b = self._solve_b(fd_L, state)
        tau, qdd_star, f_star, sat, clipped, slow = self._command(ok_a and ok_b, lb, ub)
        return self._result(t0, tau, qdd_star, f_star, w_L, fd_L, not (ok_a and ok_b), sat, clipped, slow)

    def _copy_inputs(self, q, dq, tau_ext, f_env):
        """The measurements, copied into the step's buffers; returns (q, dq, tau_ext, f_env)."""
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        meas, te, fe = self._meas, self._in_tau_ext, self._in_f_env
        meas[0] = q
        meas[1] = dq
        te[:] = tau_ext
        fe[:] = f_env
        return q, dq, te, fe

    def _weights(self, weights_L, f_d_L, fresh: bool):
        """The weights and f_d the step uses (the law's "off" made off once per new agent output,
        blended toward the safe ones while the agents are stale), set into the stack."""
        st = self.stack
        if weights_L is not None:
            if weights_L is not self._last_w or f_d_L is not self._last_fd:  # a new agent output
                self._last_w, self._last_fd = weights_L, f_d_L
                self._w_active = np.array(weights_L, dtype=float).reshape(6, 3)
                if self.off_level:
                    self._w_active = task_activation(self._w_active, self.off_level)
                self._fd_active = np.zeros(6) if f_d_L is None else np.array(f_d_L, dtype=float).reshape(6)
            weights_L, f_d_L = self._w_active, self._fd_active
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

    def _solve_a(self, state: StepState | None):
        """QP 24a within the box of its limits (the joint limits), its terms fused (``state`` None) or
        from the task classes on ``state``; returns (lb, ub, solved)."""
        m, qa, box = self.model, self.qp_a, self.limits_a
        if state is None:
            self.stack.assemble_a(qa.H, qa.c, m.B, m.J, m.Lam)
        else:
            assemble(self.tasks_a, state, qa.H, qa.c)
        box.evaluate(self.limit_ctx)
        if not box.unchanged:  # (the fast path of the joint limits: +-ddq_max, already set)
            qa.set_bounds(box.lb, box.ub)
        return box.lb, box.ub, qa.solve()

    def _solve_b(self, fd_L, state: StepState | None) -> bool:
        """QP 24b within its limits, its terms fused (``state`` None) or from the task classes on
        ``state``; FC's contact state decides whether the friction cone of eq. 9 gives rows (then the QP
        with rows is solved). Returns whether it solved."""
        m, fc, lim = self.model, self.fc, self.limits_b
        qb = self.qp_b_free  # H into the free QP (copied: rows)
        if state is None:  # (FC's contact state is found while assembling)
            self.stack.assemble_b(qb.H, m.R, m.Lam, m.Lam_inv, fd_L, m.Rt)
        else:
            assemble(self.tasks_b, state, qb.H, qb.c)
        self.limit_ctx.contact_normal_sign = fc.sign[2] if fc.in_contact[2] else 0.0
        lim.evaluate(self.limit_ctx)
        if not lim.unchanged:  # (the wrench limit's constant box: in the first period only)
            qb.set_bounds(lim.lb, lim.ub)
            if self.qp_b_rows is not None:
                self.qp_b_rows.set_bounds(lim.lb, lim.ub)
        if lim.has_rows:
            qb = self.qp_b_rows
            qb.H[:] = self.qp_b_free.H
            qb.G[:] = lim.G
            qb.h_u[:] = lim.h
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
            self.torque_law.reset()
            return tau, np.zeros(m.nv), np.zeros(6), False, False, False
        qdd_star, f_star = self.qp_a.x, self.qp_b.x
        np.dot(self._f_ope_L2, m.Rt, out=self._f_ope2)  # f_ope in W
        tau, sat, clipped, slow = self.torque_law.torque(qdd_star, f_star, lb, ub, self._f_ope,
                                                         self.limits_command, self.limit_ctx)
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
            dominant=st.dominant.copy(),
            torque_saturated=sat, accel_clipped=clipped, speed_limited=slow)
