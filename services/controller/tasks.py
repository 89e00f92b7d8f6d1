"""The tasks of QP 24 (paper section III-C) as the controller holds them: their gains, targets and
run-time state. QP 24a: :class:`IKTask` (eq. 10-11), :class:`JointPostureTask` (JC, eq. 23) and the
nullspace :class:`PostureTask`; QP 24b: :class:`AdmittanceTask` (AC, eq. 17-18) and
:class:`ContactForceTask` (FC, eq. 20-21).

The cost terms these tasks give the two QPs, and the blend that weighs them per local axis, are
computed in one place, :class:`services.controller.stacked_tasks.StackedTasks` (its module docstring
derives the blend). What is computed here is FC's contact state, its pressing directions and its
force loop (:meth:`ContactForceTask.update_local`, which StackedTasks calls every step, from what
the sensed wrench means: :mod:`services.controller.contact`) and the nullspace's inertia
(:func:`nullspace_inertia`).
"""

from __future__ import annotations

import math

import numpy as np

from services.controller.contact import tangential_friction, touching


class IKTask:
    """IK task of eq. 1/24a, ||J qdd + Jdot qdot - xdd_d||^2_{w1}, with eq. 10-11
    xdd_d = K_p e_x - K_v xdot,  K_p = diag(k_p I3, k_theta I3),  K_v = 2 sqrt(K_p)  (critically damped),
    e_x = x_d (-) x (:func:`services.controller.model.pose_error`). Holds K_p, K_v and the target pose
    x_d = (p_d, R_d) in W; the cost term is built by :meth:`StackedTasks.assemble_a
    <services.controller.stacked_tasks.StackedTasks.assemble_a>`."""

    def __init__(self, kp: float, ktheta: float):
        self.kp = np.array([kp] * 3 + [ktheta] * 3)
        self.kv = 2.0 * np.sqrt(self.kp)
        self.p_d = np.zeros(3)
        self.R_d = np.eye(3)


class JointPostureTask:
    """JC task of eq. 1/24a, ||qdd - qdd_d||^2_{eps J^T w1 J}, with eq. 23
    qdd_d = k_q (q_d - q) - 2 sqrt(k_q) dq
    (computed into ``qdd_d`` by :meth:`StackedTasks.rotate_in
    <services.controller.stacked_tasks.StackedTasks.rotate_in>` every step)."""

    def __init__(self, kq: float, q_d, epsilon: float):
        self.kq = float(kq)
        self.kdq = 2.0 * math.sqrt(kq)
        self.q_d = np.asarray(q_d, dtype=float)
        self.epsilon = float(epsilon)
        self.qdd_d = np.zeros(self.q_d.size)


def nullspace_inertia(B: np.ndarray, J: np.ndarray, Lam: np.ndarray, out: np.ndarray | None = None,
                      LJ: np.ndarray | None = None) -> np.ndarray:
    """B - J^T Lambda J = N^T B N with N = I - B^-1 J^T Lambda J, the dynamically consistent nullspace
    projector (Lambda = (J B^-1 J^T)^-1, eq. 12): the joint inertia seen by the motions that leave the
    tool still (J N = 0); symmetric positive semidefinite, zero on the directions that move the tool.
    ``out`` (n x n) and ``LJ`` (6 x n, for Lambda J): buffers to compute into."""
    LJ = np.dot(Lam, J, out=LJ)
    out = np.dot(J.T, LJ, out=out)
    np.subtract(B, out, out=out)
    return out


class PostureTask:
    """Nullspace posture term lambda_p ||qdd - qdd_d||^2_{B - J^T Lambda J} (:func:`nullspace_inertia`),
    with the qdd_d of the JC task (eq. 23): eps J^T w1 J of eq. 1 vanishes in the nullspace of J, where
    the 7-DoF arm moves freely; this term makes the JC reference (its posture spring and its damping)
    act there, and only there (J N = 0: it never moves the tool).
    Its weight is projected, not scaled by the task weights: it leaves AC and FC alone on the tool's
    directions, and the nullspace keeps its control with every axis in AC or FC (w1 = 0).

    The metric is the inertia's, with the dynamically consistent projector N = I - B^-1 J^T Lambda J,
    not the kinematic I - J^+ J: with it the minimizer is qdd = B^-1 J^T Lambda (J qdd) + N qdd_d, the
    Cartesian part resolved through the inverse of eq. 12 that eq. 5 and the wrench f* (B^-1 J^T f*)
    use too. When the environment stops the tool (a peg in its bore, a disc on the plate), the reaction
    cancels exactly what the command meant for the tool and the arm moves by N qdd_d alone; with the
    kinematic inverse, a blocked Cartesian command leaks through the dynamics into the nullspace
    (docs/controller.md, section 7; docs/decisions/0004).
    The term is built by :meth:`StackedTasks.assemble_a
    <services.controller.stacked_tasks.StackedTasks.assemble_a>`."""

    def __init__(self, joint_task: JointPostureTask, weight: float):
        self.joint_task = joint_task
        self.base_weight = float(weight)


class AdmittanceTask:
    """AC task of eq. 1/24b, ||f - f_adm||^2_{w2} (weighted in Lambda^-1 f, see
    :mod:`services.controller.stacked_tasks`), its target such that the closed loop is eq. 17,
    Lambda_d xdd + C_d xdot = f_ext. Holds Lambda_d^-1, C_d and the form of f_adm (``form``,
    "consistent" or "printed" eq. 18; :meth:`StackedTasks.assemble_b
    <services.controller.stacked_tasks.StackedTasks.assemble_b>` computes f_adm into ``f_adm``)."""

    def __init__(self, lambda_d_lin, lambda_d_rot, cd_lin, cd_rot, form: str = "consistent"):
        self.lambda_d_inv = 1.0 / np.array([lambda_d_lin] * 3 + [lambda_d_rot] * 3)
        self.cd = np.array([cd_lin] * 3 + [cd_rot] * 3)
        self.form = form
        self.f_adm = np.zeros(6)


class ContactForceTask:
    """FC task of eq. 1/24b, ||f - f_ctc||^2_{w3} (weighted in Lambda^-1 f, see
    :mod:`services.controller.stacked_tasks`); eq. 20: f_ctc = D (s * f_d^L), f_d^L in [0, bar f_d]
    (eq. 21). :meth:`update_local` gives f_ctc^L; :meth:`StackedTasks.assemble_b
    <services.controller.stacked_tasks.StackedTasks.assemble_b>` rotates it to ``f_ctc`` (D).

    SIGN CONVENTION (the one place): f_d^L >= 0 is a magnitude per local axis; the direction s_i = +-1 is
    chosen so that f_ctc presses AGAINST the sensed contact, i.e. opposite to the measured environment
    reaction: s_i = -sign(f_env^L_i) whenever |f_env^L_i| > contact_force; otherwise s_i keeps its last value
    (initially ``default_sign``). f_env is the wrench the environment exerts on the tool, so a tool pressing
    along +z feels f_env^L_z < 0 and keeps s_z = +1. An axis with a nonzero ``default_sign`` (the tool
    axis z: the tool presses forward) keeps it: a reaction pulling the tool forward along it is the bore
    wall's friction on a peg that moves back, or a snag, not a surface to press (docs/controller.md,
    section 4).
    With ``mu`` set (friction-aware), a tangential reaction on x or y inside the friction cone of the
    normal (z) reaction, |f_env^L_t| <= mu |f_env^L_z|, is friction: s_t = 0 there (nothing to press).
    With ``press_walls`` False, the axes whose ``default_sign`` is 0 keep s = 0 whatever they sense:
    FC holds zero force there, a compliance that lets the bore's walls align the peg.
    """

    def __init__(self, contact_force: float, default_sign, mu: float | None = None, ki: float = 0.0,
                 dt: float = 1e-3, damping=None, press_walls: bool = True, ki_max_speed: float = 0.0,
                 guard_speed: float = 0.0, guard_damping: float = 0.0):
        self.contact_force = float(contact_force)
        # the guarded speed: along a pressed translational axis, faster than guard_speed, a drag of
        # guard_damping per m/s of the excess adds to c_f (0 = off)
        self._guarded = guard_speed > 0.0 and guard_damping > 0.0
        self._guard_speed = np.array([guard_speed] * 3 + [np.inf] * 3)
        self._guard_damping = float(guard_damping)
        self._excess = np.zeros(6)
        # the force loop runs only while the tool stands along the axis (translational axes; 0 = always)
        self._still = np.array([ki_max_speed] * 3 + [np.inf] * 3) if ki_max_speed > 0 else None
        self._standing = np.zeros(6, dtype=bool)
        self.damping = np.zeros(6) if damping is None else np.asarray(damping, dtype=float).copy()
        self._damped = bool(self.damping.any()) or self._guarded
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

    def update_local(self, f_env_L: np.ndarray, f_d_L: np.ndarray, xdot_L: np.ndarray) -> np.ndarray:
        """Contact state, pressing directions and f_ctc^L = s * (f_d^L + correction) - |s| c_f xdot^L (eq. 20
        in L, with the force loop of :meth:`_integrate` when ``ki`` is set and the damping of ``damping``)
        for this step. The damping makes FC passive (Theorem 4 asks f_ctc^T xdot <= 0): in free motion
        along a pressed axis the tool approaches at f_d / c_f instead of accelerating under f_d, and it
        vanishes in steady contact, where xdot = 0."""
        ic = touching(f_env_L, self._threshold, out=self.in_contact, abs_out=self._abs)
        if np.count_nonzero(ic):
            np.logical_and(ic, self._follows_contact, out=self._flip)
            np.copyto(self.sign, -np.sign(f_env_L), where=self._flip)
            if self.mu is not None:
                for t in tangential_friction(f_env_L, self.mu, self.contact_force):
                    self.sign[t] = 0.0
        if self.ki_dt:
            self._integrate(f_d_L, xdot_L)
            np.add(f_d_L, self.correction, out=self._err)
            np.multiply(self.sign, self._err, out=self.f_ctc_L)
        else:
            np.multiply(self.sign, f_d_L, out=self.f_ctc_L)
        if self._damped:  # only along the axes FC presses (a drag elsewhere reaches them through Lambda^-1)
            np.multiply(self.damping, xdot_L, out=self._drag)
            if self._guarded:
                self._drag += self._guard_drag(xdot_L)
            np.abs(self.sign, out=self._pressed)
            self._drag *= self._pressed
            self.f_ctc_L -= self._drag
        return self.f_ctc_L

    def _guard_drag(self, xdot_L: np.ndarray) -> np.ndarray:
        """A guarded move along the pressed axes: c_g sign(xdot) max(0, |xdot| - v_g) per translational
        axis. A peg freed from the rim slides down its bore against only the walls' friction, at
        (f_d - friction) / c_f = 25-40 mm/s with c_f alone, and meets the bore's bottom there: 10 ms
        contact-force peaks of 45-68 N, over the real arm's 60 N reflex. With the guard it runs at
        about v_g + (f_d - friction - c_f v_g) / (c_f + c_g). Below v_g (steady contact, a pressing
        tool that rings) nothing changes."""
        ex = self._excess
        np.abs(xdot_L, out=ex)
        ex -= self._guard_speed
        np.maximum(ex, 0.0, out=ex)
        ex *= self._guard_damping
        np.copysign(ex, xdot_L, out=ex)
        return ex

    def _integrate(self, f_d_L: np.ndarray, xdot_L: np.ndarray | None = None) -> None:
        """The force loop: on each axis FC owns alone (w3 = 1), in contact, with f_d > 0, where the
        tool stands along it (|xdot^L| <= ``ki_max_speed``, when set: a tool sliding along the pressed
        axis, a peg down a bore, feels only the walls' friction; docs/decisions/0014),
        correction += k_i dt (f_d - |f_env|), held within +-f_d (the pressing force stays in [0, 2 f_d]);
        elsewhere the correction leaks back to 0 at the same rate (a blend keeps its in-between force; an
        integral there would drive any w3 > 0 to f_d). The model terms the open-loop f_ctc = f_d leaves
        out (the IK axes' pull against friction through Lambda, the arm's own friction) otherwise show as
        a steady offset of the contact force."""
        on, err, corr = self._on, self._err, self.correction
        np.greater_equal(self.share, 1.0, out=on)
        on &= self.in_contact
        on &= f_d_L > 0.0
        if self._still is not None and xdot_L is not None:
            np.less_equal(np.abs(xdot_L), self._still, out=self._standing)
            on &= self._standing
        np.subtract(f_d_L, self._abs, out=err)  # self._abs = |f_env^L| of this step
        np.copyto(err, -corr, where=~on)
        err *= self.ki_dt
        corr += err
        np.minimum(corr, f_d_L, out=corr)
        np.maximum(corr, -f_d_L, out=corr)
