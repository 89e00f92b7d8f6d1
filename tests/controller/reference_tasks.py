"""The Pink-style reference implementation of QP 24's cost terms, a test oracle (the controller never
imports it). Each task says its Jacobian A, its target b and its weight W, all in W axes, and the QP's
terms are summed one task at a time from 1/2 ||A x - b||^2_W:
    H += A^T W A,   c -= A^T W b,
with the world weights of eq. 8 formed as full 6x6 matrices D diag(w^L) D^T. The production
implementation, :class:`services.controller.stacked_tasks.StackedTasks`, fuses the same sums in L (its
module docstring derives them); tests/controller/test_qp.py checks that both give the same H and c.

QP 24a (x = qdd): :class:`IKCost` (eq. 10-11), :class:`JointPostureCost` (JC, eq. 23),
:class:`PostureCost`, :class:`IdleAxisAcceleration` and :class:`Tikhonov`. QP 24b (x = f):
:class:`AdmittanceCost` (AC, eq. 18), :class:`ContactForceCost` (FC, eq. 20), :class:`IdleAxisWrench`.
The oracle reads the controller's tasks for their gains and targets only, and FC's local force
f_ctc^L of the step: the contact state, the pressing sign and the force loop behind it are production
(``ContactForceTask.update_local``), checked by tests of their own.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from services.controller.model import RobotModel


def block_rotation(R: np.ndarray) -> np.ndarray:
    """D = blockdiag(R, R) of eq. 3."""
    return np.kron(np.eye(2), R)


def to_local(R: np.ndarray, v_W: np.ndarray) -> np.ndarray:
    """v^L = D^T v (eq. 2): a 6-vector (wrench or twist) from W axes to L axes."""
    return block_rotation(R).T @ v_W


def to_world(R: np.ndarray, v_L: np.ndarray) -> np.ndarray:
    """v = D v^L: a 6-vector from L axes to W axes."""
    return block_rotation(R) @ v_L


def world_weights(R: np.ndarray, weights_L: np.ndarray) -> np.ndarray:
    """The world weights w1, w2, w3 (3x6x6) of eq. 8, w_i = D diag(w_i^L) D^T, from the 6x3 local table."""
    D = block_rotation(R)
    return np.array([D @ np.diag(weights_L[:, i]) @ D.T for i in range(3)])


class TaskContext:
    """What the cost terms of one control step read (W axes unless named _L)."""

    def __init__(self, model: RobotModel, weights_L: np.ndarray, f_ext: np.ndarray, f_env: np.ndarray,
                 f_ctc_L: np.ndarray):
        self.model = model  # RobotModel, already updated
        self.w = world_weights(model.R, weights_L)  # w1, w2, w3 of eq. 8
        self.f_ext = f_ext
        self.f_env = f_env
        self.f_env_L = to_local(model.R, f_env)
        self.f_ctc = to_world(model.R, f_ctc_L)  # eq. 20: f_ctc = D f_ctc^L


class CostTerm:
    """A quadratic cost 1/2 ||A x - b||^2_W; subclasses give A, b, W (``None`` A = identity)."""

    def jacobian(self, ctx: TaskContext) -> np.ndarray | None:
        return None

    def target(self, ctx: TaskContext) -> np.ndarray:
        raise NotImplementedError

    def weight(self, ctx: TaskContext) -> np.ndarray | float:
        raise NotImplementedError

    def add_to(self, H: np.ndarray, c: np.ndarray, ctx: TaskContext) -> None:
        """H += A^T W A, c -= A^T W b."""
        A, b, W = self.jacobian(ctx), self.target(ctx), self.weight(ctx)
        if A is None:
            A = np.eye(H.shape[0])
        WA = W * A if isinstance(W, float) else W @ A
        H += A.T @ WA
        c -= WA.T @ b


class IKCost(CostTerm):
    """IK of eq. 1/24a: ||J qdd + Jdot qdot - xdd_d||^2_{w1}, xdd_d = K_p e_x - K_v xdot (eq. 10-11),
    e_x = [p_d - p; log3(R_d R^T)]."""

    def __init__(self, ik):
        self.ik = ik

    def jacobian(self, ctx):
        return ctx.model.J

    def target(self, ctx):
        m, ik = ctx.model, self.ik
        e_x = np.concatenate((ik.p_d - m.p, pin.log3(ik.R_d @ m.R.T)))
        return ik.kp * e_x - ik.kv * m.xdot - m.Jdqd

    def weight(self, ctx):
        return ctx.w[0]


def joint_target(jc, model: RobotModel) -> np.ndarray:
    """qdd_d = k_q (q_d - q) - 2 sqrt(k_q) dq of eq. 23."""
    return jc.kq * (jc.q_d - model.q) - 2.0 * np.sqrt(jc.kq) * model.dq


class JointPostureCost(CostTerm):
    """JC of eq. 1/24a: ||qdd - qdd_d||^2_{eps J^T w1 J}, qdd_d of eq. 23."""

    def __init__(self, jc):
        self.jc = jc

    def target(self, ctx):
        return joint_target(self.jc, ctx.model)

    def weight(self, ctx):
        J = ctx.model.J
        return self.jc.epsilon * (J.T @ ctx.w[0] @ J)


class PostureCost(CostTerm):
    """The nullspace posture term lambda_p ||qdd - qdd_d||^2_{B - J^T Lambda J}, qdd_d of eq. 23."""

    def __init__(self, posture):
        self.posture = posture

    def target(self, ctx):
        return joint_target(self.posture.joint_task, ctx.model)

    def weight(self, ctx):
        m = ctx.model
        return self.posture.base_weight * (m.B - m.J.T @ m.Lam @ m.J)


class IdleAxisAcceleration(CostTerm):
    """QP 24a: ||J qdd||^2_{w2 + w3}: no Cartesian acceleration of its own on the axes AC and FC own."""

    def jacobian(self, ctx):
        return ctx.model.J

    def target(self, ctx):
        return np.zeros(6)

    def weight(self, ctx):
        return ctx.w[1] + ctx.w[2]


class Tikhonov(CostTerm):
    """lambda ||x||^2."""

    def __init__(self, weight: float):
        self._w = float(weight)

    def target(self, ctx):
        return np.zeros(ctx.model.nv)

    def weight(self, ctx):
        return self._w


class WrenchCost(CostTerm):
    """A task of QP 24b, weighted in the acceleration its wrench gives the tool:
    ||Lambda^-1 (f - f_target)||^2_W (Lambda^-1 = J B^-1 J^T, eq. 12). Subclasses give ``wrench``."""

    def wrench(self, ctx) -> np.ndarray:
        raise NotImplementedError

    def jacobian(self, ctx):
        return ctx.model.Lam_inv

    def target(self, ctx):
        return ctx.model.Lam_inv @ self.wrench(ctx)


class AdmittanceCost(WrenchCost):
    """AC of eq. 1/24b: ||f - f_adm||^2_{w2}, f_adm in the task's form ("consistent": the closed loop is
    eq. 17; "printed": eq. 18)."""

    def __init__(self, ac):
        self.ac = ac

    def wrench(self, ctx):
        m, ac = ctx.model, self.ac
        if ac.form == "consistent":
            return m.Lam @ (ac.lambda_d_inv * (ctx.f_ext - ac.cd * m.xdot) - m.Jdqd) - ctx.f_ext
        return m.Lam @ (ac.lambda_d_inv * ctx.f_ext - m.Jdqd) - ctx.f_ext - ac.cd * m.xdot

    def weight(self, ctx):
        return ctx.w[1]


class ContactForceCost(CostTerm):
    """FC of eq. 1/24b: ||Lambda^-1 f - a_ctc||^2_{w3}, with the target decoupled from the rest of the
    contact wrench, a_ctc = Lambda^-1 (f_ctc - f_env) + D diag(D^T Lambda^-1 D) f_env^L."""

    def jacobian(self, ctx):
        return ctx.model.Lam_inv

    def target(self, ctx):
        m = ctx.model
        D = block_rotation(m.R)
        own = np.diag(D.T @ m.Lam_inv @ D) * ctx.f_env_L
        return m.Lam_inv @ (ctx.f_ctc - ctx.f_env) + D @ own

    def weight(self, ctx):
        return ctx.w[2]


class IdleAxisWrench(WrenchCost):
    """QP 24b: ||Lambda^-1 f||^2_{w1}: no wrench on the axes IK owns."""

    def wrench(self, ctx):
        return np.zeros(6)

    def weight(self, ctx):
        return ctx.w[0]


def reference_terms(cfg, ctl, q, dq, tau_ext, f_env, weights_L):
    """H, c of QP 24a and 24b summed task by task for the last step of the controller ``ctl`` (made from
    the configuration ``cfg``) at (q, dq), with the measured tau_ext, f_env (W) and the weights it used;
    returns (Ha, ca, Hb, cb, ctx)."""
    c = cfg.controller
    m = RobotModel(cfg.robot, c.lambda_damping)
    m.update(q, dq)
    ctx = TaskContext(m, weights_L, m.JTpinv @ tau_ext, np.asarray(f_env, dtype=float), ctl.fc.f_ctc_L)
    terms_a = [IKCost(ctl.ik), JointPostureCost(ctl.jc), IdleAxisAcceleration(), PostureCost(ctl.posture),
               Tikhonov(c.tikhonov_qdd)]
    terms_b = [AdmittanceCost(ctl.ac), ContactForceCost(), IdleAxisWrench()]
    Ha, ca, Hb, cb = np.zeros((m.nv, m.nv)), np.zeros(m.nv), np.zeros((6, 6)), np.zeros(6)
    for term in terms_a:
        term.add_to(Ha, ca, ctx)
    for term in terms_b:
        term.add_to(Hb, cb, ctx)
    return Ha, ca, Hb, cb, ctx
