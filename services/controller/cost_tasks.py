"""The tasks of QP 24 as classes over one per-step state: the readable reference of the step's math.

Each task of the paper (section III-C) is a class that says, from a :class:`StepState` computed
once per control step, its least-squares term 1/2 ||A x - b||^2_W (:meth:`CostTask.terms`: ``A``
(``None``: the identity), ``b`` and ``W``, all in W axes); a QP's terms are the sum over the tasks
that the configuration names (``controller.tasks_a``, ``controller.tasks_b``), one task at a time
(:func:`assemble`): ``H += A^T W A``, ``c -= A^T W b``.

QP 24a (x = qdd): :class:`IK` (eq. 10-11), :class:`JointPosture` (JC, eq. 23),
:class:`IdleAxisAcceleration`, :class:`Posture` and :class:`Tikhonov` (the regularization of the
blend); QP 24b (x = f): :class:`Admittance` (AC, eq. 17-18), :class:`ContactForce` (FC, eq. 20-21)
and :class:`IdleAxisWrench`. The world weights are eq. 8's full matrices ``D diag(w^L) D^T``.

:class:`services.controller.stacked_tasks.StackedTasks` computes the same sums fused in L, the fast
path (``controller.backend: fused``); ``controller.backend: python`` assembles the QPs from these
classes instead, and a test holds the two together. A new task is a class with ``qp`` and
``terms``, registered by name (:func:`register`) and named in the config: docs/controller.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from services.controller.tasks import nullspace_inertia

ACCELERATION, WRENCH = "24a", "24b"   # the QP a task belongs to: x = qdd, or x = f


def block_rotation(R: np.ndarray) -> np.ndarray:
    """D = blockdiag(R, R) of eq. 3."""
    return np.kron(np.eye(2), R)


def world_weights(R: np.ndarray, weights_L: np.ndarray) -> np.ndarray:
    """The world weights w1, w2, w3 (3 x 6 x 6) of eq. 8, w_i = D diag(w_i^L) D^T, from the 6 x 3
    local table."""
    D = block_rotation(R)
    return np.array([D @ np.diag(weights_L[:, i]) @ D.T for i in range(3)])


@dataclasses.dataclass(frozen=True)
class StepState:
    """Everything a task reads in one control step, computed once (W axes unless named ``_L``).

    The robot: ``q``, ``dq`` (n), the tcp's ``p``, ``R``, its Jacobian ``J`` (6 x n), ``Jdqd`` (J̇q̇),
    ``xdot`` (J q̇), the joint inertia ``B``, the Cartesian inertia ``Lam`` and its inverse ``Lam_inv``
    (eq. 12). The targets and the forces: ``e_x`` (eq. 10's pose error), ``qdd_d`` (eq. 23), the
    external wrench ``f_ext`` (J^{T+} tau_ext), the sensed one ``f_env`` and ``f_env_L``, FC's wrench
    ``f_ctc`` (eq. 20, from its contact state this step). The weights: ``weights_L`` (6 x 3, after
    the activation and the safe blend) and ``w`` (eq. 8, 3 x 6 x 6)."""

    q: np.ndarray
    dq: np.ndarray
    p: np.ndarray
    R: np.ndarray
    J: np.ndarray
    Jdqd: np.ndarray
    xdot: np.ndarray
    B: np.ndarray
    Lam: np.ndarray
    Lam_inv: np.ndarray
    e_x: np.ndarray
    qdd_d: np.ndarray
    f_ext: np.ndarray
    f_env: np.ndarray
    f_env_L: np.ndarray
    f_ctc: np.ndarray
    weights_L: np.ndarray
    w: np.ndarray

    @property
    def n(self) -> int:
        return self.q.size

    @classmethod
    def of(cls, model, e_x, qdd_d, f_ext, f_env_L, f_ctc_L, weights_L) -> StepState:
        """The state from an updated :class:`~services.controller.model.RobotModel` and the step's
        vectors (copied: the state does not change when the controller's buffers do)."""
        D = block_rotation(model.R)
        arrays = dict(q=model.q, dq=model.dq, p=model.p, R=model.R, J=model.J, Jdqd=model.Jdqd,
                      xdot=model.xdot, B=model.B, Lam=model.Lam, Lam_inv=model.Lam_inv, e_x=e_x,
                      qdd_d=qdd_d, f_ext=f_ext, f_env=D @ f_env_L, f_env_L=f_env_L, f_ctc=D @ f_ctc_L,
                      weights_L=weights_L)
        arrays = {k: np.array(v, dtype=float) for k, v in arrays.items()}
        return cls(**arrays, w=world_weights(arrays["R"], arrays["weights_L"]))


class CostTask:
    """A term 1/2 ||A x - b||^2_W of one QP (``qp``: :data:`ACCELERATION` or :data:`WRENCH`)."""

    qp = ACCELERATION

    def terms(self, s: StepState) -> tuple[np.ndarray | None, np.ndarray, np.ndarray | float]:
        """``(A, b, W)`` of this step; ``A`` None is the identity, ``W`` a matrix or a number."""
        raise NotImplementedError


def add_term(H: np.ndarray, c: np.ndarray, A, b, W) -> None:
    """H += A^T W A, c -= A^T W b (``A`` None: the identity; ``W`` a matrix or a number)."""
    if A is None:
        A = np.eye(H.shape[0])
    WA = W * A if np.ndim(W) == 0 else W @ A
    H += A.T @ WA
    c -= WA.T @ b


def assemble(tasks, s: StepState, H: np.ndarray, c: np.ndarray) -> None:
    """H, c (overwritten) of the QP whose tasks are ``tasks``, summed one task at a time."""
    H[:] = 0.0
    c[:] = 0.0
    for task in tasks:
        add_term(H, c, *task.terms(s))


# --- QP 24a ------------------------------------------------------------------------------------------
class IK(CostTask):
    """IK, eq. 1/24a with eq. 10-11: ||J qdd + J̇q̇ - ẍ_d||^2_{w1}, ẍ_d = K_p e_x - K_v ẋ."""

    def __init__(self, ik):
        self.kp, self.kv = ik.kp, ik.kv

    def terms(self, s):
        return s.J, self.kp * s.e_x - self.kv * s.xdot - s.Jdqd, s.w[0]


class JointPosture(CostTask):
    """JC, eq. 1/24a with eq. 23: ||qdd - qdd_d||^2_{eps J^T w1 J}, qdd_d = k_q (q_d - q) - 2 √k_q q̇."""

    def __init__(self, jc):
        self.epsilon = jc.epsilon

    def terms(self, s):
        return None, s.qdd_d, self.epsilon * (s.J.T @ s.w[0] @ s.J)


class IdleAxisAcceleration(CostTask):
    """The blend in QP 24a: ||J qdd||^2_{w2 + w3}, no Cartesian acceleration of its own on the axes
    that AC and FC own (paper III-A: the variable of no active task is set to null)."""

    def terms(self, s):
        return s.J, np.zeros(6), s.w[1] + s.w[2]


class Posture(CostTask):
    """The nullspace posture term lambda_p ||qdd - qdd_d||^2_{B - J^T Lam J}, qdd_d of eq. 23
    (:class:`services.controller.tasks.PostureTask` says why)."""

    def __init__(self, posture):
        self.weight = posture.base_weight

    def terms(self, s):
        return None, s.qdd_d, self.weight * nullspace_inertia(s.B, s.J, s.Lam)


class Tikhonov(CostTask):
    """t_a ||qdd||^2: keeps QP 24a's Hessian positive definite (paper III-A's regularization)."""

    def __init__(self, weight: float):
        self.weight = float(weight)

    def terms(self, s):
        return None, np.zeros(s.n), self.weight


# --- QP 24b ------------------------------------------------------------------------------------------
class WrenchTask(CostTask):
    """A task of QP 24b weighted in the acceleration its wrench gives the tool:
    ||Lam^-1 f - a||^2_W (Lam^-1 = J B^-1 J^T, eq. 12); subclasses give ``acceleration`` and ``W``."""

    qp = WRENCH

    def acceleration(self, s: StepState) -> np.ndarray:
        raise NotImplementedError

    def weight(self, s: StepState):
        raise NotImplementedError

    def terms(self, s):
        return s.Lam_inv, self.acceleration(s), self.weight(s)


class Admittance(WrenchTask):
    """AC, eq. 1/24b with eq. 17-18: ||Lam^-1 (f - f_adm)||^2_{w2}; "consistent": the closed loop is
    eq. 17, Lam_d ẍ + C_d ẋ = f_ext; "printed": eq. 18 as printed."""

    def __init__(self, ac):
        self.lambda_d_inv, self.cd, self.form = ac.lambda_d_inv, ac.cd, ac.form

    def wrench(self, s):
        if self.form == "consistent":
            return s.Lam @ (self.lambda_d_inv * (s.f_ext - self.cd * s.xdot) - s.Jdqd) - s.f_ext
        return s.Lam @ (self.lambda_d_inv * s.f_ext - s.Jdqd) - s.f_ext - self.cd * s.xdot

    def acceleration(self, s):
        return s.Lam_inv @ self.wrench(s)

    def weight(self, s):
        return s.w[1]


class ContactForce(WrenchTask):
    """FC, eq. 1/24b with eq. 20-21: ||Lam^-1 f - a_ctc||^2_{w3}, f_ctc = D (s f_d^L) from FC's
    contact state, decoupled from the rest of the contact wrench:
    a_ctc = Lam^-1 (f_ctc - f_env) + D diag(D^T Lam^-1 D) f_env^L (docs/controller.md, section 4)."""

    def acceleration(self, s):
        D = block_rotation(s.R)
        own = np.diag(D.T @ s.Lam_inv @ D) * s.f_env_L
        return s.Lam_inv @ (s.f_ctc - s.f_env) + D @ own

    def weight(self, s):
        return s.w[2]


class IdleAxisWrench(WrenchTask):
    """The blend in QP 24b: ||Lam^-1 f||^2_{w1}, no wrench on the axes IK owns."""

    def acceleration(self, s):
        return np.zeros(6)

    def weight(self, s):
        return s.w[0]


# --- the tasks by name -------------------------------------------------------------------------------
Factory = Callable[[object], CostTask]   # the controller (its gains: ik, jc, posture, ac, fc, cfg) -> task

TASKS: dict[str, Factory] = {
    "ik": lambda ctl: IK(ctl.ik),
    "joint_posture": lambda ctl: JointPosture(ctl.jc),
    "idle_axis_acceleration": lambda ctl: IdleAxisAcceleration(),
    "posture": lambda ctl: Posture(ctl.posture),
    "tikhonov": lambda ctl: Tikhonov(ctl.cfg.tikhonov_qdd),
    "admittance": lambda ctl: Admittance(ctl.ac),
    "contact_force": lambda ctl: ContactForce(),
    "idle_axis_wrench": lambda ctl: IdleAxisWrench(),
}


def register(name: str, factory: Factory) -> None:
    """Make a task class known by ``name`` to ``controller.tasks_a`` / ``tasks_b``."""
    TASKS[name] = factory


def build_tasks(names, ctl, qp: str) -> list[CostTask]:
    """The tasks ``names`` of QP ``qp`` for the controller ``ctl``; a clear error for an unknown
    name or a task of the other QP."""
    tasks = []
    for name in names:
        if name not in TASKS:
            raise ValueError(f"controller: unknown task {name!r} (known: {', '.join(sorted(TASKS))})")
        task = TASKS[name](ctl)
        if task.qp != qp:
            raise ValueError(f"controller: task {name!r} belongs to QP {task.qp}, not {qp}")
        tasks.append(task)
    return tasks
