"""Cost terms of QP 24 (paper section III-C), in the style of Pink: a task says its Jacobian A, its
target b and its weight W; the base class turns that into the QP terms of 1/2 ||A x - b||^2_W:
    H += A^T W A,   c -= A^T W b.
QP 24a (x = qdd): :class:`IKTask` (eq. 10-11), :class:`JointPostureTask` (JC, eq. 23), :class:`PostureTask`,
:class:`IdleAxisAcceleration` and :class:`Tikhonov`. QP 24b (x = f): :class:`AdmittanceTask` (AC, eq. 18),
:class:`ContactForceTask` (FC, eq. 20-21), :class:`IdleAxisWrench`, :class:`Tikhonov`.

The blend (paper III-A, "the optimization variable not associated with any active task is set to null").
Per local axis, each QP also pulls its own variable toward zero with the weight of the tasks that act
through the *other* QP: the Cartesian acceleration J qdd with w2 + w3 in 24a, the wrench f with w1 in 24b.
The wrench tasks of 24b are weighted in the acceleration their wrench gives the tool, Lambda^-1 f
(Lambda = (J B^-1 J^T)^-1 of eq. 12), not in f itself: Lambda couples translation and rotation at the
tcp, so a wrench blended per axis would leak across axes (a push on link 7 with translation in AC and
rotation in IK moved the tool at 1.9 F / C_d). Each axis's minimizer is then exactly the weighted mean
of its targets, with the weights summing to 1:
    (J qdd*)_i = w1_i (xdd_d - Jdot dq)_i,
    (Lambda^-1 f*)_i = w2_i (Lambda^-1 f_adm)_i + w3_i (Lambda^-1 f_ctc)_i
(in L; FC's term is decoupled from the rest of the contact wrench, :meth:`ContactForceTask.target`),
so each task's effect is its weight, whatever its scale, instead of IK winning 24a at any w1 > 0
against a 1e-7 Tikhonov term. With eq. 4, one local axis closes as
    Lambda xdd = f_ext + w1 Lambda (K_p e_x - K_v xdot) + w2 (Lambda/Lambda_d - 1) f_ext
                 - w2 (Lambda/Lambda_d) C_d xdot + w3 (s f_d - c_f xdot)                 (cf. eq. 35),
(Lambda read as the axis's 1 / (Lambda^-1)_ii, f_ext through Lambda^-1 where the axis is not in AC),
which is eq. 10-11 for w1 = 1, eq. 17 for w2 = 1 and a damped contact force for w3 = 1. With the
weights held, V = 1/2 xdot^T Lambda xdot + 1/2 w1 e^T Lambda K_p e has dV/dt = -w1 xdot^T Lambda K_v xdot
- w2 xdot^T Lambda Lambda_d^-1 C_d xdot + xdot^T (f_ext-terms) + w3 f_ctc^T xdot: every task term is a
spring, a damper or the contact force, so the condition of Theorem 4 (f_ctc^T xdot <= 0) still
suffices (FC's damping adds -c_f xdot^2 to it); eq. 5's feedback (J^+ w1 J (...), see
``TorqueLaw.torque``) is scaled by w1.

All tasks read a :class:`TaskContext` filled once per step (model terms, world weights of eq. 8,
measured wrenches), so quantities shared by several tasks (J^T w1 J) are computed once.
"""

from __future__ import annotations

import math

import numpy as np

from services.controller.model import pose_error


class TaskContext:
    """What the tasks of one control step read (W axes unless named _L)."""

    def __init__(self, model, n: int = 7):
        self.model = model  # RobotModel, already updated
        self.w = np.zeros((3, 6, 6))  # w1, w2, w3 of eq. 8
        self.JtW1J = np.zeros((n, n))  # J^T w1 J (the JC weight of 24a)
        self.p_d = np.zeros(3)
        self.R_d = np.eye(3)
        self.f_ext = np.zeros(6)
        self.f_env = np.zeros(6)
        self.f_env_L = np.zeros(6)
        self.f_d_L = np.zeros(6)

    def refresh(self) -> None:
        """Shared products, after the model and the weights of this step are set."""
        J = self.model.J
        np.dot(J.T, self.w[0] @ J, out=self.JtW1J)


class Task:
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
        scalar = isinstance(W, float)
        if A is None:
            if scalar:
                H.flat[:: H.shape[0] + 1] += W
                c -= W * b
            else:
                H += W
                c -= W @ b
            return
        WA = W * A if scalar else W @ A
        H += A.T @ WA
        c -= WA.T @ b


class IKTask(Task):
    """IK task of eq. 1/24a: ||J qdd + Jdot qdot - xdd_d||^2_{w1}, with eq. 10-11
    xdd_d = K_p e_x - K_v xdot,  K_p = diag(k_p I3, k_theta I3),  K_v = 2 sqrt(K_p)  (critically damped),
    e_x = x_d (-) x (translation difference, rotation log3(R_d R^T), W axes)."""

    def __init__(self, kp: float, ktheta: float):
        self.kp = np.array([kp] * 3 + [ktheta] * 3)
        self.kv = 2.0 * np.sqrt(self.kp)
        self.e_x = np.zeros(6)
        self.xdd_d = np.zeros(6)
        self._b = np.zeros(6)

    def target(self, ctx: TaskContext) -> np.ndarray:
        m = ctx.model
        pose_error(ctx.p_d, ctx.R_d, m.p, m.R, out=self.e_x)
        np.multiply(self.kp, self.e_x, out=self.xdd_d)
        self.xdd_d -= self.kv * m.xdot
        np.subtract(self.xdd_d, m.Jdqd, out=self._b)
        return self._b

    def add_to(self, H, c, ctx):
        b = self.target(ctx)
        H += ctx.JtW1J
        c -= ctx.model.J.T @ (ctx.w[0] @ b)


class JointPostureTask(Task):
    """JC task of eq. 1/24a: ||qdd - qdd_d||^2_{eps J^T w1 J},
    eq. 23: qdd_d = k_q (q_d - q) - 2 sqrt(k_q) dq."""

    def __init__(self, kq: float, q_d, epsilon: float):
        self.kq = float(kq)
        self.kdq = 2.0 * math.sqrt(kq)
        self.q_d = np.asarray(q_d, dtype=float)
        self.epsilon = float(epsilon)
        self.qdd_d = np.zeros(self.q_d.size)

    def target(self, ctx):
        m = ctx.model
        np.subtract(self.q_d, m.q, out=self.qdd_d)
        self.qdd_d *= self.kq
        self.qdd_d -= self.kdq * m.dq
        return self.qdd_d

    def weight(self, ctx):
        return self.epsilon * ctx.JtW1J

    def add_to(self, H, c, ctx):
        b = self.target(ctx)  # computed once per step; PostureTask reuses it
        H += self.epsilon * ctx.JtW1J
        c -= self.epsilon * (ctx.JtW1J @ b)


def nullspace_inertia(B: np.ndarray, J: np.ndarray, Lam: np.ndarray) -> np.ndarray:
    """B - J^T Lambda J = N^T B N with N = I - B^-1 J^T Lambda J, the dynamically consistent nullspace
    projector (Lambda = (J B^-1 J^T)^-1, eq. 12): the joint inertia seen by the motions that leave the
    tool still (J N = 0); symmetric positive semidefinite, zero on the directions that move the tool."""
    return B - J.T @ (Lam @ J)


class PostureTask(Task):
    """Nullspace posture term lambda_p ||qdd - qdd_d||^2_{B - J^T Lambda J}: eps J^T w1 J of eq. 1
    vanishes in the nullspace of J, where the 7-DoF arm moves freely; this term makes the JC reference
    (its posture spring and its damping) act there, and only there (J N = 0: it never moves the tool).
    Its weight is projected, not scaled by the task weights: it leaves AC and FC alone on the tool's
    directions, and the nullspace keeps its control with every axis in AC or FC (w1 = 0).

    The metric is the inertia's, with the dynamically consistent projector N = I - B^-1 J^T Lambda J,
    not the kinematic I - J^+ J: with it the minimizer is qdd = B^-1 J^T Lambda (J qdd) + N qdd_d, the
    Cartesian part resolved through the inverse of eq. 12 that eq. 5 and the wrench f* (B^-1 J^T f*)
    use too. When the environment stops the tool (a peg in its bore, a disc on the plate), the reaction
    cancels exactly what the command meant for the tool and the arm moves by N qdd_d alone; with the
    kinematic inverse, a blocked Cartesian command leaks through the dynamics into the nullspace, and a
    peg held in its bore under an unreachable target drove the arm through it at its joint speed limits."""

    def __init__(self, joint_task: JointPostureTask, weight: float):
        self.joint_task = joint_task
        self.base_weight = float(weight)

    def target(self, ctx):
        return self.joint_task.qdd_d  # filled by JointPostureTask.add_to earlier in the same step

    def weight(self, ctx):
        m = ctx.model
        return self.base_weight * nullspace_inertia(m.B, m.J, m.Lam)


class IdleAxisAcceleration(Task):
    """QP 24a: ||J qdd||^2_{w2 + w3}: on the axes AC and FC own, the QP adds no Cartesian acceleration of
    its own (the wrench f* of QP 24b drives them; f_adm already cancels Jdot dq). Target 0, weight
    J^T (w2 + w3) J in W (eq. 8 rotates the diagonal)."""

    def jacobian(self, ctx):
        return ctx.model.J

    def target(self, ctx):
        return np.zeros(6)

    def weight(self, ctx):
        return ctx.w[1] + ctx.w[2]


class WrenchTask(Task):
    """A task of QP 24b, weighted in the acceleration its wrench gives the tool:
    ||Lambda^-1 (f - f_target)||^2_W (Lambda^-1 = J B^-1 J^T, eq. 12). Subclasses give ``wrench``."""

    def wrench(self, ctx) -> np.ndarray:
        raise NotImplementedError

    def jacobian(self, ctx):
        return ctx.model.Lam_inv

    def target(self, ctx):
        return ctx.model.Lam_inv @ self.wrench(ctx)


class IdleAxisWrench(WrenchTask):
    """QP 24b: ||Lambda^-1 f||^2_{w1}: on the axes IK owns, no wrench (the acceleration of QP 24a drives
    them)."""

    def wrench(self, ctx):
        return np.zeros(6)

    def weight(self, ctx):
        return ctx.w[0]


class Tikhonov(Task):
    """lambda ||x||^2: keeps the Hessians of both QPs positive definite when all tasks of an axis are off
    (paper III-A: 'the resulting QP Hessians are regularized'), so that variable goes to 0."""

    def __init__(self, weight: float, n: int):
        self._w = float(weight)
        self._zero = np.zeros(n)

    def target(self, ctx):
        return self._zero

    def weight(self, ctx):
        return self._w

    def add_to(self, H, c, ctx):
        H.flat[:: H.shape[0] + 1] += self._w


class AdmittanceTask(WrenchTask):
    """AC task of eq. 1/24b: ||f - f_adm||^2_{w2} (in the metric of :class:`WrenchTask`). Target so that the
    closed loop is eq. 17,
    Lambda_d xdd + C_d xdot = f_ext:
      'consistent': f_adm = Lambda (Lambda_d^-1 (f_ext - C_d xdot) - Jdot dq) - f_ext
      'printed'   : f_adm = (Lambda Lambda_d^-1 - I) f_ext - (C_d J + Lambda Jdot) dq        (eq. 18)
    (equal when Lambda = Lambda_d; with the printed form the steady velocity is
    Lambda Lambda_d^-1 F / C_d)."""

    def __init__(self, lambda_d_lin, lambda_d_rot, cd_lin, cd_rot, form: str = "consistent"):
        self.lambda_d_inv = 1.0 / np.array([lambda_d_lin] * 3 + [lambda_d_rot] * 3)
        self.cd = np.array([cd_lin] * 3 + [cd_rot] * 3)
        self.form = form
        self.f_adm = np.zeros(6)

    def wrench(self, ctx):
        m = ctx.model
        if self.form == "consistent":
            u = self.lambda_d_inv * (ctx.f_ext - self.cd * m.xdot) - m.Jdqd
            np.dot(m.Lam, u, out=self.f_adm)
            self.f_adm -= ctx.f_ext
        else:
            np.dot(m.Lam, self.lambda_d_inv * ctx.f_ext - m.Jdqd, out=self.f_adm)
            self.f_adm -= ctx.f_ext + self.cd * m.xdot
        return self.f_adm

    def weight(self, ctx):
        return ctx.w[1]


class ContactForceTask(WrenchTask):
    """FC task of eq. 1/24b: ||f - f_ctc||^2_{w3} (in the metric of :class:`WrenchTask`);
    eq. 20: f_ctc = D (s * f_d^L), f_d^L in [0, bar f_d] (eq. 21).

    SIGN CONVENTION (the one place): f_d^L >= 0 is a magnitude per local axis; the direction s_i = +-1 is
    chosen so that f_ctc presses AGAINST the sensed contact, i.e. opposite to the measured environment
    reaction: s_i = -sign(f_env^L_i) whenever |f_env^L_i| > contact_force; otherwise s_i keeps its last value
    (initially ``default_sign``). f_env is the wrench the environment exerts on the tool, so a tool pressing
    along +z feels f_env^L_z < 0 and keeps s_z = +1. An axis with a nonzero ``default_sign`` (the tool
    axis z: the tool presses forward) keeps it: a reaction pulling the tool forward along it is the bore
    wall's friction on a peg that moves back, or a snag, not a surface to press; following it turned FC
    into a pull that threw a half-inserted peg 37 mm out of the bore, and IK then drove it back onto the
    rim at 0.4 m/s (a 2 kN impact).
    With ``mu`` set (friction-aware), a tangential reaction on x or y inside the friction cone of the
    normal (z) reaction, |f_env^L_t| <= mu |f_env^L_z|, is friction: s_t = 0 there (nothing to press).
    With ``press_walls`` False, the axes whose ``default_sign`` is 0 keep s = 0 whatever they sense:
    FC holds zero force there, a compliance that lets the bore's walls align the peg.
    """

    def __init__(self, contact_force: float, default_sign, mu: float | None = None, ki: float = 0.0,
                 dt: float = 1e-3, damping=None, press_walls: bool = True):
        self.contact_force = float(contact_force)
        self.damping = np.zeros(6) if damping is None else np.asarray(damping, dtype=float).copy()
        self._damped = bool(self.damping.any())
        self._drag = np.zeros(6)
        self._pressed = np.zeros(6)  # |s|: the axes FC presses along
        self.mu = mu
        self.ki_dt = float(ki) * float(dt)
        self.share = np.zeros(6)  # w3^L, set with the weights: the loop runs where FC owns the axis
        self.correction = np.zeros(6)  # the integral of (f_d - |f_env|) per local axis [N, N m]
        self._err = np.zeros(6)
        self._on = np.zeros(6, dtype=bool)
        self.default_sign = np.asarray(default_sign, dtype=float).copy()
        self.sign = self.default_sign.copy()
        # the axes whose direction the contact sets
        self._follows_contact = (self.default_sign == 0.0) & press_walls
        self._flip = np.zeros(6, dtype=bool)
        self.f_ctc_L = np.zeros(6)
        self.f_ctc = np.zeros(6)
        self.in_contact = np.zeros(6, dtype=bool)
        self._threshold = np.array(self.contact_force)  # 0-d: a Python scalar costs a conversion per call
        self._abs = np.zeros(6)

    def reset(self) -> None:
        self.sign[:] = self.default_sign
        self.correction[:] = 0.0

    def wrench(self, ctx):
        """f_ctc as computed by :meth:`update` this step (the controller calls update first: the contact
        state it finds also decides whether the friction cone is imposed)."""
        return self.f_ctc

    def target(self, ctx):
        """The acceleration FC asks of each axis, decoupled from the rest of the contact wrench:
        Lambda^-1 (f_ctc - f_env) + D diag(Lambda_L^-1) f_env^L (Lambda_L^-1 = D^T Lambda^-1 D).
        In contact the pressed axis cannot accelerate, so its normal force balances everything that
        would accelerate it; Lambda^-1's off-diagonal terms let the tangential reaction (the friction
        of a sliding disc, ~7 N turning with each circle) and the contact moments push on it too.
        Cancelling those terms leaves f_env^L_i = -f_ctc^L_i on an axis FC owns alone; the axis's own
        reaction (Lambda_L^-1)_ii f_env^L_i stays, since that is the force FC regulates."""
        m = ctx.model
        target = m.Lam_inv @ (self.f_ctc - ctx.f_env)
        R = m.R
        for b in (0, 1):
            block = m.Lam_inv[3 * b:3 * b + 3, 3 * b:3 * b + 3]
            own = np.einsum("ik,ij,jk->k", R, block, R) * ctx.f_env_L[3 * b:3 * b + 3]  # diag(R^T A R)
            target[3 * b:3 * b + 3] += R @ own
        return target

    def update_local(self, f_env_L: np.ndarray, f_d_L: np.ndarray, xdot_L: np.ndarray) -> np.ndarray:
        """Contact state, pressing directions and f_ctc^L = s * (f_d^L + correction) - |s| c_f xdot^L (eq. 20
        in L, with the force loop of :meth:`_integrate` when ``ki`` is set and the damping of ``damping``)
        for this step. The damping makes FC passive (Theorem 4 asks f_ctc^T xdot <= 0): in free motion
        along a pressed axis the tool approaches at f_d / c_f instead of accelerating under f_d, and it
        vanishes in steady contact, where xdot = 0."""
        ic = self.in_contact
        np.greater(np.abs(f_env_L, out=self._abs), self._threshold, out=ic)
        if np.count_nonzero(ic):
            np.logical_and(ic, self._follows_contact, out=self._flip)
            np.copyto(self.sign, -np.sign(f_env_L), where=self._flip)
            if self.mu is not None:
                for t in tangential_friction(f_env_L, self.mu, self.contact_force):
                    self.sign[t] = 0.0
        if self.ki_dt:
            self._integrate(f_d_L)
            np.add(f_d_L, self.correction, out=self._err)
            np.multiply(self.sign, self._err, out=self.f_ctc_L)
        else:
            np.multiply(self.sign, f_d_L, out=self.f_ctc_L)
        if self._damped:  # only along the axes FC presses (a drag elsewhere reaches them through Lambda^-1)
            np.multiply(self.damping, xdot_L, out=self._drag)
            np.abs(self.sign, out=self._pressed)
            self._drag *= self._pressed
            self.f_ctc_L -= self._drag
        return self.f_ctc_L

    def _integrate(self, f_d_L: np.ndarray) -> None:
        """The force loop: on each axis FC owns alone (w3 = 1), in contact, with f_d > 0,
        correction += k_i dt (f_d - |f_env|), held within +-f_d (the pressing force stays in [0, 2 f_d]);
        elsewhere the correction leaks back to 0 at the same rate (a blend keeps its in-between force; an
        integral there would drive any w3 > 0 to f_d). The model terms the open-loop f_ctc = f_d leaves
        out (the IK axes' pull against friction through Lambda, the arm's own friction) otherwise show as
        a steady offset of the contact force."""
        on, err, corr = self._on, self._err, self.correction
        np.greater_equal(self.share, 1.0, out=on)
        on &= self.in_contact
        on &= f_d_L > 0.0
        np.subtract(f_d_L, self._abs, out=err)  # self._abs = |f_env^L| of this step
        np.copyto(err, -corr, where=~on)
        err *= self.ki_dt
        corr += err
        np.minimum(corr, f_d_L, out=corr)
        np.maximum(corr, -f_d_L, out=corr)

    def update(self, ctx) -> np.ndarray:
        """Contact state, pressing directions and f_ctc of eq. 20 for this step."""
        R = ctx.model.R
        xdot = ctx.model.xdot
        self.update_local(ctx.f_env_L, ctx.f_d_L, np.concatenate((R.T @ xdot[:3], R.T @ xdot[3:])))
        self.f_ctc[:3] = R @ self.f_ctc_L[:3]
        self.f_ctc[3:] = R @ self.f_ctc_L[3:]
        return self.f_ctc

    def weight(self, ctx):
        return ctx.w[2]


def tangential_friction(f_env_L, mu: float, contact_force: float) -> tuple[int, ...]:
    """The local tangential axes (0 = x, 1 = y) whose sensed reaction is friction: the tool presses
    along z (|f_env^L_z| > contact_force) and the tangential reaction lies inside the friction cone
    of the normal one, contact_force < |f_env^L_t| <= mu |f_env^L_z| (eq. 9 read as a test)."""
    normal = abs(f_env_L[2])
    if normal <= contact_force:
        return ()
    cone = mu * normal
    return tuple(t for t in (0, 1) if contact_force < abs(f_env_L[t]) <= cone)


def observed_f_env(f_env_L, mu: float, contact_force: float, pressing_sign=None) -> np.ndarray:
    """f_env^L as the agents observe it (eq. 25), reading 0 where the reaction is no surface that
    axis could press:

    * a tangential reaction that is friction (:func:`tangential_friction`). Otherwise the x-y agents
      take rim friction under the pressing peg for a contact of their own and leave IK, and the peg
      stops short of the hole instead of being guided to it (VI-B-1);
    * along an axis with a pressing direction (``pressing_sign``, the controller's
      ``fd_default_sign``), a reaction that pulls the tool *forward*, toward the work. A contact only
      pushes; a forward pull is the bore's friction holding a peg that the operator pulls out, and
      read as contact it keeps that axis in FC, pressing the peg back in against the hand (Fig. 7)."""
    out = np.array(f_env_L, dtype=float, copy=True)
    for t in tangential_friction(out, mu, contact_force):
        out[t] = 0.0
    if pressing_sign is not None:
        out[np.asarray(pressing_sign) * out > contact_force] = 0.0
    return out
