"""The cost terms of QP 24a (x = qdd) and QP 24b (x = f) (paper section III-C), fused for the 1 kHz
path (:class:`StackedTasks`): the one implementation of their math. Each task is a weighted least
squares 1/2 ||A x - b||^2_W, and the QP's terms are their sum, H = sum A^T W A, c = -sum A^T W b:
  24a: IK (eq. 10-11)   ||J qdd + Jdot dq - xdd_d||^2_{w1},   xdd_d = K_p e_x - K_v xdot,
       JC (eq. 23)      ||qdd - qdd_d||^2_{eps J^T w1 J},     qdd_d = k_q (q_d - q) - 2 sqrt(k_q) dq,
       idle axes        ||J qdd||^2_{w2 + w3},
       posture          lambda_p ||qdd - qdd_d||^2_{B - J^T Lambda J}  (tasks.PostureTask),
       Tikhonov         t_a ||qdd||^2;
  24b: AC (eq. 17-18)   ||Lambda^-1 (f - f_adm)||^2_{w2},
       FC (eq. 20-21)   ||Lambda^-1 f - a_ctc||^2_{w3}  (a_ctc: FC's decoupled target, _decouple_contact),
       idle axes        ||Lambda^-1 f||^2_{w1}
(w1, w2, w3 the world weights of eq. 8, D diag(w^L) D^T; the task objects of
:mod:`services.controller.tasks` hold the gains and the targets).

The blend (paper III-A, "the optimization variable not associated with any active task is set to null").
Per local axis, each QP also pulls its own variable toward zero with the weight of the tasks that act
through the *other* QP (the idle-axis terms): the Cartesian acceleration J qdd with w2 + w3 in 24a, the
wrench f with w1 in 24b. The wrench tasks of 24b are weighted in the acceleration their wrench gives the
tool, Lambda^-1 f (Lambda = (J B^-1 J^T)^-1 of eq. 12), not in f itself: Lambda couples translation and
rotation at the tcp, so a wrench blended per axis would leak across axes (docs/controller.md,
section 2). Each axis's minimizer is then
exactly the weighted mean of its targets, with the weights summing to 1:
    (J qdd*)_i = w1_i (xdd_d - Jdot dq)_i,
    (Lambda^-1 f*)_i = w2_i (Lambda^-1 f_adm)_i + w3_i (Lambda^-1 f_ctc)_i
(in L; FC's term is decoupled from the rest of the contact wrench, :meth:`StackedTasks._decouple_contact`),
so each task's effect is its weight, whatever its scale, instead of IK winning 24a at any w1 > 0
against a 1e-7 Tikhonov term (the Tikhonov term, paper III-A's "the resulting QP Hessians are
regularized", only keeps H positive definite where all tasks of an axis are off). With eq. 4, one
local axis closes as
    Lambda xdd = f_ext + w1 Lambda (K_p e_x - K_v xdot) + w2 (Lambda/Lambda_d - 1) f_ext
                 - w2 (Lambda/Lambda_d) C_d xdot + w3 (s f_d - c_f xdot)                 (cf. eq. 35),
(Lambda read as the axis's 1 / (Lambda^-1)_ii, f_ext through Lambda^-1 where the axis is not in AC),
which is eq. 10-11 for w1 = 1, eq. 17 for w2 = 1 and a damped contact force for w3 = 1. With the
weights held, V = 1/2 xdot^T Lambda xdot + 1/2 w1 e^T Lambda K_p e has dV/dt = -w1 xdot^T Lambda K_v xdot
- w2 xdot^T Lambda Lambda_d^-1 C_d xdot + xdot^T (f_ext-terms) + w3 f_ctc^T xdot: every task term is a
spring, a damper or the contact force, so the condition of Theorem 4 (f_ctc^T xdot <= 0) still
suffices (FC's damping adds -c_f xdot^2 to it); eq. 5's feedback (J^+ w1 J (...), see
``TorqueLaw.torque``) is scaled by w1.

The sums are formed in a few large products done in the local frame L, where the weights of eq. 8 are
diagonal (class docstring); :mod:`services.controller.cost_tasks` sums the same terms task by task in
W, one class per task (``controller.backend: python``; tests/controller/test_cost_tasks.py holds both
together).
"""

from __future__ import annotations

import numpy as np

from services.controller.tasks import (
    AdmittanceTask,
    ContactForceTask,
    IKTask,
    JointPostureTask,
    PostureTask,
    nullspace_inertia,
)

# The step's 6-vectors: rows of StackedTasks.V (W axes) and .VL (the same in L, rotate_in).
E_X, XDOT, JDOT_QDOT, J_QDD_D, F_EXT, F_ENV = range(6)
F_ADM, F_CTC = range(2)  # rows of StackedTasks.S: the AC and FC wrenches in L


class StackedTasks:
    """The tasks of QP 24a (IK, JC, idle axes, posture, Tikhonov) and QP 24b (AC, FC, idle axes) fused:
    the sum of the terms of the module docstring in ~25 numpy calls. Everything is done in L, where the
    weights of eq. 8 are diagonal:
    with D = blockdiag(R, R) and J_L = D^T J,
      24a: H = J_L^T diag(w1^L + w2^L + w3^L + eps w1^L) J_L + lambda_p P + t_a I
             = J^T J + eps J^T w1 J + lambda_p P + t_a I   (each row of weights sums to 1; J_L^T J_L = J^T J),
           P = B - J^T Lambda J (the nullspace's inertia, tasks.nullspace_inertia),
           c = J_L^T diag(w1^L) (-b^L - eps J_L qdd_d) - lambda_p P qdd_d  (b^L = D^T b, IK task);
      24b: H = Lambda^-1 D diag(w1^L + w2^L + w3^L) D^T Lambda^-1 = Lambda^-2,
           c = -Lambda^-1 D (w2^L * D^T Lambda^-1 f_adm + w3^L * D^T Lambda^-1 f_ctc)
    (24b weighted in Lambda^-1 f: see the module docstring).
    K_p, K_v, Lambda_d, C_d are scalars per 3-block, so they commute with D. The rows of ``V`` are the
    step's 6-vectors in W (``VL`` the same in L), named by E_X ... F_ENV and as attributes (``e_x``,
    ``f_ext_L``, ...); ``ac.f_adm``, ``fc.f_ctc_L``/``fc.f_ctc`` become views of these buffers."""

    def __init__(self, ik: IKTask, jc: JointPostureTask, posture: PostureTask, ac: AdmittanceTask,
                 fc: ContactForceTask, tikhonov: float, n: int = 7):
        """``tikhonov``: t_a, the Tikhonov weight of QP 24a."""
        self.ik, self.jc, self.posture, self.ac, self.fc = ik, jc, posture, ac, fc
        self.n = n
        self.eps, self.t_a = jc.epsilon, float(tikhonov)
        self._eps0, self._t_a0 = np.array(self.eps), np.array(self.t_a)  # 0-d (no conversion per step)
        self._pw0 = np.array(posture.base_weight)
        self.V = np.zeros((6, 6))
        self.VL = np.zeros((6, 6))
        self._V3, self._VL3 = self.V.reshape(12, 3), self.VL.reshape(12, 3)
        # Row views, made once (a view costs a call). Who writes them each step:
        #   e_x        QPController.step (eq. 10's pose error, model.pose_error)
        #   xdot       RobotModel.update (J dq, into this row: model.xdot_out)
        #   jdot_qdot  QPController.step (model.Jdqd)
        #   j_qdd_d_L  rotate_in (J_L qdd_d of eq. 23; L only, 0 in W)
        #   f_ext      QPController.step (J^{T+} tau_ext, eq. 12)
        #   f_env      QPController.step (the F/T reading in W; or only f_env_L, straight from the sensor)
        # and rotate_in fills every L row from its W row.
        self.e_x, self.xdot, self.jdot_qdot, _, self.f_ext, self.f_env = self.V
        self.e_x_L, self.xdot_L, _, self.j_qdd_d_L, self.f_ext_L, self.f_env_L = self.VL
        # IK target, -b^L - eps J_L qdd_d from VL rows 0-3 (per block: one row of coefficients)
        self._VL_ik = self.VL[E_X:J_QDD_D + 1].reshape(4, 2, 3).transpose(1, 0, 2)  # (block, row, axis)
        self._K_ik = np.array([[[-ik.kp[3 * b], ik.kv[3 * b], 1.0, -self.eps]] for b in (0, 1)])
        # AC: u from V rows 1-4 (W); f_adm = Lambda u - g
        self._V_ac = self.V[XDOT:F_EXT + 1].reshape(4, 2, 3).transpose(1, 0, 2)
        li, cd = ac.lambda_d_inv, ac.cd
        self._K_ac = {  # consistent: u = Lambda_d^-1 (f_ext - C_d xdot) - Jdot dq, g = f_ext
            "consistent": np.array([[[-li[3 * b] * cd[3 * b], -1.0, 0.0, li[3 * b]]] for b in (0, 1)]),
            # printed eq. 18: u = Lambda_d^-1 f_ext - Jdot dq, g = f_ext + C_d xdot
            "printed": np.array([[[0.0, -1.0, 0.0, li[3 * b]]] for b in (0, 1)])}
        self._u = np.zeros(6)
        self._u3 = self._u.reshape(2, 1, 3)
        self._g = np.zeros(6)
        self._nb = np.zeros(6)  # -b^L - eps J_L qdd_d
        self._nb3 = self._nb.reshape(2, 1, 3)
        self.WJ = np.zeros((6, n))  # diag(w1^L) J_L
        self._JtW1J = np.zeros((n, n))  # J^T w1 J = J_L^T diag(w1^L) J_L (the JC weight, eq. 8 in L)
        self.JL = np.zeros((2, 3, n))
        self._JL2 = self.JL.reshape(6, n)
        self._JL2T, self._WJT = self._JL2.T, self.WJ.T  # views, made once
        # [q; dq; q_d] -> qdd_d of eq. 23 in one product
        self.meas3 = np.zeros((3, n))
        self.meas3[2] = jc.q_d
        self._G3 = np.array([-jc.kq, -jc.kdq, jc.kq])
        # QP 24b: S rows f_adm^L, f_ctc^L; F2 rows f_adm, f_ctc (W); A2 their accelerations Lambda^-1 f
        self.S = np.zeros((2, 6))
        self._fadm_L3 = self.S[F_ADM].reshape(2, 3)
        fc.f_ctc_L = self.S[F_CTC]
        self._fctc_L3 = self.S[F_CTC].reshape(2, 3)
        self._F2 = np.zeros((2, 6))  # rows f_adm, f_ctc in W
        ac.f_adm = self._F2[0]
        fc.f_ctc = self._F2[1]
        self._fadm3, self._fctc3 = ac.f_adm.reshape(2, 3), fc.f_ctc.reshape(2, 3)
        self._A2, self._A2_L = np.zeros((2, 6)), np.zeros((2, 6))  # Lambda^-1 f_adm, Lambda^-1 f_ctc (W, L)
        self._A2_3, self._A2_L3 = self._A2.reshape(4, 3), self._A2_L.reshape(4, 3)
        self._A2_Lr1 = self._A2_L[1]
        # FC's decoupling (_decouple_contact)
        self._t6, self._t6L, self._t6W = np.zeros(6), np.zeros(6), np.zeros(6)
        self._Lb, self._LbR, self._dLi = np.zeros((2, 3, 3)), np.zeros((2, 3, 3)), np.zeros((2, 3))
        self._na_L, self._na = np.zeros(6), np.zeros(6)  # -a^L, -a
        self._na_L3, self._na3 = self._na_L.reshape(2, 3), self._na.reshape(2, 3)
        self.c_b = np.zeros(6)
        self._T2 = np.zeros((2, 6))
        self._T2r = list(self._T2)
        self.f_adm_L, self.f_ctc_L = self.S
        self._Lam_b = np.eye(6)
        self._views = {}
        self._LJ = np.zeros((6, n))  # the posture term's Lambda J, lambda_p P, lambda_p P qdd_d
        self._P7, self._t7 = np.zeros((n, n)), np.zeros(n)
        self.set_weights(np.tile([1.0, 0.0, 0.0], (6, 1)))

    def set_weights(self, w_L: np.ndarray) -> None:
        """The parts that change only with the local weights (6x3) (every agent output, or during a blend)."""
        self.w1 = w_L[:, 0].reshape(6, 1).copy()
        self._w1_JL = np.repeat(self.w1, self.n, axis=1)  # w1 per row of J_L, full shape: no broadcasting
        self.neg_w23 = -w_L[:, 1:].T.copy()  # (2, 6): -w2^L, -w3^L
        self.fc.share[:] = w_L[:, 2]
        self.w1_row = w_L[:, 0].copy()  # (6) the IK share per local axis (eq. 5's re-anchoring)
        self.dominant = np.argmax(w_L, axis=1)
        self.wT3 = w_L.T.reshape(3, 2, 3).copy()  # (task, block, axis): weights_W_diag in one product
        self.wT6 = self.wT3.reshape(6, 3)  # the same as rows (task, block)

    def _view(self, H: np.ndarray, kind: str) -> np.ndarray:
        """Cached writeable view of the diagonal of a square H (``kind`` "diag"; the controller passes the
        same H every step)."""
        v = self._views.get(kind)
        if v is None or v[0] is not H:
            v = self._views[kind] = (H, H.reshape(-1)[:: H.shape[0] + 1])
        return v[1]

    def rotate_in(self, R: np.ndarray, J: np.ndarray, Rt: np.ndarray | None = None) -> None:
        """VL = D^T V (rows, eq. 2: v^L = D^T v), J_L = D^T J; then JC's target of eq. 23,
        qdd_d = k_q (q_d - q) - 2 sqrt(k_q) dq (into ``jc.qdd_d``; meas3 = [q; dq; q_d] must be set), and
        row 3 of VL gets J_L qdd_d. ``Rt``: R.T if the caller has it (a view made once)."""
        np.dot(self._V3, R, out=self._VL3)  # rows v^T R = (R^T v)^T (np.dot: less overhead than matmul)
        np.matmul(R.T if Rt is None else Rt, J.reshape(2, 3, self.n), out=self.JL)
        np.dot(self._G3, self.meas3, out=self.jc.qdd_d)  # eq. 23: k_q (q_d - q) - 2 sqrt(k_q) dq
        np.dot(self._JL2, self.jc.qdd_d, out=self.j_qdd_d_L)

    def assemble_a(self, H: np.ndarray, c: np.ndarray, B: np.ndarray, J: np.ndarray, Lam: np.ndarray) -> None:
        """H, c of QP 24a (after :meth:`rotate_in`). B, J, Lam: the joint inertia, the Jacobian (W) and
        Lambda of eq. 12, for the posture term. IK's target is eq. 10-11 per 3-block in L,
        b^L = K_p e_x^L - K_v xdot^L - (Jdot dq)^L (K_p, K_v scalars per block); the idle-axis term
        J^T (w2 + w3) J completes IK's J^T w1 J to J^T J (each row of weights sums to 1) with target 0;
        the posture term is lambda_p P with P = :func:`~services.controller.tasks.nullspace_inertia`
        and JC's qdd_d; t_a I the Tikhonov term."""
        JtW1J = self._JtW1J
        np.multiply(self._w1_JL, self._JL2, out=self.WJ)
        np.dot(self._JL2T, self.WJ, out=JtW1J)
        np.dot(self._JL2T, self._JL2, out=H)  # J^T (w1 + w2 + w3) J: IK and the idle-axis term
        np.multiply(JtW1J, self._eps0, out=self._P7)
        H += self._P7  # JC: eps J^T w1 J
        d = self._view(H, "diag")
        d += self._t_a0
        np.matmul(self._K_ik, self._VL_ik, out=self._nb3)
        np.dot(self._WJT, self._nb, out=c)
        # the posture term: lambda_p P (qdd - qdd_d), P = B - J^T Lambda J
        P = nullspace_inertia(B, J, Lam, out=self._P7, LJ=self._LJ)
        P *= self._pw0
        H += P
        np.dot(P, self.jc.qdd_d, out=self._t7)
        c -= self._t7

    def assemble_b(self, H: np.ndarray, R: np.ndarray, Lam: np.ndarray, Lam_inv: np.ndarray,
                   f_d_L: np.ndarray, Rt: np.ndarray | None = None) -> None:
        """H and c_b (= ``self.c_b``) of QP 24b, f_adm (AC) and f_ctc (FC, eq. 20) in W and L
        (``Rt``: R.T if the caller has it). The tasks are weighted in the acceleration their wrench gives
        the tool, Lambda^-1 f (see the module docstring): H = Lambda^-2, c = -Lambda^-1 D a^L with
        a^L = w2^L * (D^T Lambda^-1 f_adm) + w3^L * (D^T Lambda^-1 f_ctc) (the idle-axis term, weight w1
        and target 0, completes H to Lambda^-2). AC's target, so that the closed loop is eq. 17,
        Lambda_d xdd + C_d xdot = f_ext:
          'consistent': f_adm = Lambda (Lambda_d^-1 (f_ext - C_d xdot) - Jdot dq) - f_ext
          'printed'   : f_adm = (Lambda Lambda_d^-1 - I) f_ext - (C_d J + Lambda Jdot) dq        (eq. 18)
        (equal when Lambda = Lambda_d; with the printed form the steady velocity is
        Lambda Lambda_d^-1 F / C_d). FC's: f_ctc^L from
        :meth:`ContactForceTask.update_local <services.controller.tasks.ContactForceTask.update_local>`
        (contact state, pressing sign, damping, force loop), f_ctc = D f_ctc^L (eq. 20), decoupled by
        :meth:`_decouple_contact`."""
        Rt = R.T if Rt is None else Rt
        ac = self.ac
        np.matmul(self._K_ac[ac.form], self._V_ac, out=self._u3)
        np.dot(Lam, self._u, out=ac.f_adm)
        if ac.form == "consistent":
            ac.f_adm -= self.f_ext
        else:
            np.multiply(ac.cd, self.xdot, out=self._g)
            self._g += self.f_ext
            ac.f_adm -= self._g
        np.dot(self._fadm3, R, out=self._fadm_L3)  # f_adm^L
        self.update_contact(Rt, f_d_L)
        np.dot(self._F2, Lam_inv, out=self._A2)  # rows (Lambda^-1 f_adm)^T, (Lambda^-1 f_ctc)^T (symmetric)
        np.dot(self._A2_3, R, out=self._A2_L3)  # ... in L
        self._decouple_contact(R, Rt, Lam_inv)
        np.multiply(self.neg_w23, self._A2_L, out=self._T2)
        np.add(self._T2r[0], self._T2r[1], out=self._na_L)  # -a^L
        np.dot(self._na_L3, Rt, out=self._na3)  # -a = -D a^L
        np.dot(Lam_inv, self._na, out=self.c_b)
        np.dot(Lam_inv, Lam_inv, out=H)
        self._Lam_b = Lam

    def update_contact(self, Rt: np.ndarray, f_d_L: np.ndarray) -> None:
        """FC's contact state of this step and its wrench, f_ctc^L (into S[F_CTC], eq. 20 in L:
        :meth:`ContactForceTask.update_local <services.controller.tasks.ContactForceTask.update_local>`)
        and f_ctc = D f_ctc^L (``Rt`` = R^T)."""
        self.fc.update_local(self.f_env_L, f_d_L, self.xdot_L)
        np.dot(self._fctc_L3, Rt, out=self._fctc3)

    def _decouple_contact(self, R: np.ndarray, Rt: np.ndarray, Lam_inv: np.ndarray) -> None:
        """The acceleration FC asks of each axis, decoupled from the rest of the contact wrench:
        a_ctc = Lambda^-1 (f_ctc - f_env) + D diag(Lambda_L^-1) f_env^L (Lambda_L^-1 = D^T Lambda^-1 D),
        i.e. row 1 of A2_L -= D^T Lambda^-1 f_env - diag(Lambda_L^-1) f_env^L.
        In contact the pressed axis cannot accelerate, so its normal force balances everything that
        would accelerate it; Lambda^-1's off-diagonal terms let the tangential reaction (the friction
        of a sliding disc, ~7 N turning with each circle) and the contact moments push on it too.
        Cancelling those terms leaves f_env^L_i = -f_ctc^L_i on an axis FC owns alone; the axis's own
        reaction (Lambda_L^-1)_ii f_env^L_i stays, since that is the force FC regulates."""
        f_env_L = self.f_env_L  # (f_env in W is not filled when the F/T reading maps straight to L)
        np.dot(f_env_L.reshape(2, 3), Rt, out=self._t6W.reshape(2, 3))  # f_env = D f_env^L
        np.dot(Lam_inv, self._t6W, out=self._t6)
        np.dot(self._t6.reshape(2, 3), R, out=self._t6L.reshape(2, 3))  # D^T Lambda^-1 f_env
        blocks = self._Lb
        blocks[0] = Lam_inv[:3, :3]
        blocks[1] = Lam_inv[3:, 3:]
        np.matmul(blocks, R, out=self._LbR)  # A_bb R
        np.multiply(self._LbR, R, out=self._LbR)
        np.sum(self._LbR, axis=1, out=self._dLi)  # diag(R^T A_bb R) per block, (2, 3)
        np.multiply(self._dLi.reshape(6), f_env_L, out=self._t6)
        self._t6 -= self._t6L
        self._A2_Lr1 += self._t6

    def wrench_minimizer(self, out: np.ndarray) -> None:
        """The unconstrained minimizer -H^-1 c of QP 24b (after :meth:`assemble_b`) into ``out`` (6), in
        closed form: H = Lambda^-2 and c = -Lambda^-1 a, so x = Lambda a (no factorization)."""
        np.dot(self._Lam_b, self._na, out=out)
        np.negative(out, out=out)
