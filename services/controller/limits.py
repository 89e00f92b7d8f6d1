"""The safety limits of the controller (paper section III-B), each a :class:`~.limit_interface.Limit`
whose ``inequalities`` gives its part of one stage (QP 24a, QP 24b, or the command of eq. 4):

- :class:`JointAccelerationLimit` (QP 24a, box): the q-ddot bounds from joint position, velocity and
  acceleration limits by the invariance (viability) method of Del Prete, RA-L 2018 (paper ref. [26]).
- :class:`WrenchLimit` (QP 24b, box): -f_max <= f <= f_max (paper: +-20 N, +-5 N m).
- :class:`FrictionCone` (QP 24b, 4 rows in contact): the linearized friction cone U(mu) f <= 0 of
  eq. 9, in the local contact frame.
- :class:`ToolSpeedLimit` (command, 1 row when it binds): the bound on the tool tip's speed
  (``robot.tcp_speed_max``) as one row on the commanded acceleration of eq. 4.

And how the command of eq. 4 is brought within them after the QPs: :func:`scale_into_bounds` (the box)
and :func:`project_into_box_and_row` (the box and a row).
"""

from __future__ import annotations

import numpy as np

from services.controller.limit_interface import (
    COMMAND,
    QP_ACCELERATION,
    QP_WRENCH,
    Inequalities,
    Limit,
    LimitContext,
)


class JointAccelerationLimit(Limit):
    """Acceleration bounds that keep every sampled state within the joint limits (Del Prete, RA-L 2018).

    With the next state q+ = q + dt dq + dt^2/2 qdd and dq+ = dq + dt qdd, four bound families:
      position   : q_min <= q+ <= q_max
      velocity   : |dq+| <= dq_max
      viability  : from (q+, dq+) the joint can still stop before the limit with |qdd| <= qdd_max,
                   (dq+)^2 <= 2 qdd_max (q_max - q+) for dq+ > 0 (and the mirror for q_min): a quadratic
                   inequality in qdd solved in closed form (Del Prete's computeAccLimitsFromViability)
      acceleration: |qdd| <= qdd_max
    Starting from a viable state, the intersection is never empty (Del Prete, Th. 1), and any qdd in it
    keeps the next state viable, so position, velocity and acceleration limits hold at every sample.
    If the state is not viable (pushed by an external force), the families are intersected in priority
    order acceleration > velocity > viability > position, each lower one yielding to the higher (the
    result is the admissible value nearest to the lower family: maximum braking).
    As a :class:`Limit`: the box of QP 24a (:meth:`bounds` at the measured state).
    """

    stage = QP_ACCELERATION

    def __init__(self, q_min, q_max, dq_max, ddq_max, dt: float):
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.dq_max = np.asarray(dq_max, dtype=float)
        self.ddq_max = np.asarray(ddq_max, dtype=float)
        self.dt = dt = float(dt)
        n = self.q_min.size
        # Mirrored form: row 0 is the joint, row 1 the joint seen with q -> -q, so that every family is an
        # upper bound U (2 x n): ub = U[0], lb = -U[1]. One vectorized pass computes both sides.
        self._sign = np.array([[1.0], [-1.0]])
        self._lim = np.stack((self.q_max, -self.q_min))
        self._a = np.stack((self.ddq_max, self.ddq_max))
        self._v_dt = np.stack((self.dq_max, self.dq_max)) / dt
        self._a_dt2 = self._a * dt * dt
        self._two_a = 2.0 * self._a
        self._k_pos = 2.0 / (dt * dt)
        self._inv_2dt2 = 1.0 / (2.0 * dt * dt)
        self._4dt2 = 4.0 * dt * dt
        self.U = np.zeros((2, n))
        # scratch of bounds() and _viability_into(); their scalars as 0-d arrays (a Python float costs a
        # conversion in every ufunc call)
        self._buf = tuple(np.zeros((2, n)) for _ in range(8))
        self._vbuf = tuple(np.zeros((2, n)) for _ in range(5))
        self._vmask = np.zeros((2, n), dtype=bool)
        self._k = {name: np.array(v) for name, v in (
            ("dt", dt), ("neg_dt", -dt), ("two_dt", 2.0 * dt), ("4dt2", self._4dt2),
            ("inv_2dt2", self._inv_2dt2), ("k_pos", self._k_pos), ("zero", 0.0), ("-inf", -np.inf))}
        self.lb = np.zeros(n)
        self.ub = np.zeros(n)
        # Fast path: farther than D from both limits and |dq| <= dq_max - dt qdd_max, every family is looser
        # than +-qdd_max (the state after any |qdd| <= qdd_max still stops in time), so the bounds are the
        # acceleration limits. D = (dq_max + dt a)^2 / (2 a) + dt dq_max + dt^2 a.
        a, v = self.ddq_max, self.dq_max
        d_safe = (v + dt * a) ** 2 / (2.0 * a) + dt * v + dt * dt * a + 1e-9
        self._fast_lo = self.q_min + d_safe
        self._fast_hi = self.q_max - d_safe
        self._fast_v = v - dt * a
        self.fast_path = False
        self._fast_mid = np.zeros((2, n))  # the fast-path test as one |[q; dq] - mid| < half (row 1: dq)
        self._fast_half = np.zeros((2, n))
        self._fast_tmp = np.zeros((2, n))
        # Velocity path: as far from the limits, but only |dq| <= v + dt a (= dq_max): the viability and
        # position families are still looser than +-qdd_max (the D above covers a stop from dq_max + dt a),
        # so the bounds are the velocity family merged with the acceleration limits (the same values as the
        # full computation, where the looser families leave the merge unchanged).
        self.velocity_path = True
        self.path = ""  # which of "fast", "velocity", "full" the last bounds() took
        self._vel_v = np.zeros(n)
        self._t_q, self._t_dq, self._half_q = self._fast_tmp[0], self._fast_tmp[1], self._fast_half[0]
        self._neg_a_rev = -self._a[::-1]
        self._fast_for = None  # the (lo, hi, v) arrays _fast_mid/_fast_half were made from
        self._ineq = Inequalities(self.lb, self.ub)

    def inequalities(self, ctx: LimitContext) -> Inequalities:
        """The box of QP 24a at the measured state; unchanged while the fast path holds (+-qdd_max)."""
        was_fast = self.fast_path
        self.bounds(ctx.q, ctx.dq, ctx.qdq)
        self._ineq.unchanged = was_fast and self.fast_path
        return self._ineq

    def _viability_into(self, DQ, LQ, out) -> None:
        """Upper bound of the viability family on the mirrored state (Del Prete's closed form) into ``out``:
        the largest qdd with (dq + dt qdd)^2 <= 2 a (LQ - dt^2/2 qdd), and at least -dq/dt, from DQ and
        LQ = q_lim - q - dt dq (preallocated scratch, 0-d constants, no temporaries):
            stop = dq / -dt,  b = 2 dt dq + a dt^2,  c = dq^2 - 2 a LQ,  delta = b^2 - 4 dt^2 c,
            root = (sqrt(max(delta, 0)) - b) / (2 dt^2)  (-inf where delta < 0),  out = max(root, stop)."""
        k, (S, B, C, D, T), mask = self._k, self._vbuf, self._vmask
        np.divide(DQ, k["neg_dt"], out=S)
        np.multiply(k["two_dt"], DQ, out=B)
        B += self._a_dt2
        np.multiply(DQ, DQ, out=C)
        np.multiply(self._two_a, LQ, out=T)
        C -= T
        np.multiply(B, B, out=D)
        np.multiply(k["4dt2"], C, out=T)
        D -= T
        np.maximum(D, k["zero"], out=out)
        np.sqrt(out, out=out)
        out -= B
        out *= k["inv_2dt2"]
        np.less(D, k["zero"], out=mask)
        np.copyto(out, k["-inf"], where=mask)  # no real root: only the 'stop' value, as in Del Prete's code
        np.maximum(out, S, out=out)

    def bounds(self, q: np.ndarray, dq: np.ndarray,
               qdq: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lb, ub) of qdd for the state (q, dq) (``qdq``: the same stacked as [q; dq], if the caller has it);
        the arrays are reused between calls.

        Priority merge, mirrored: the current interval is U (ub = U[0], lb = -U[1]); a lower-priority family
        V is restricted to it by V <- min(max(V, -U[::-1]), U) (nearest admissible point) and becomes U.
        (Preallocated buffers and 0-d constants: the arithmetic of the plain expressions, op for op.)"""
        if self.is_fast(q, dq, qdq):
            if not self.fast_path:  # the arrays already hold +-qdd_max when the last call was fast too
                self.ub[:] = self.ddq_max
                np.negative(self.ddq_max, out=self.lb)
            self.fast_path, self.path = True, "fast"
            return self.lb, self.ub
        self.fast_path = False
        k, (Q, DQ, Qn, LQ, V1, V2, V3, NU) = self._k, self._buf
        n = self.q_min.size
        if self.velocity_path and np.count_nonzero(self._t_q < self._half_q) \
                + np.count_nonzero(self._t_dq <= self._vel_v) == 2 * n:  # |[q; dq] - mid| from is_fast
            np.multiply(self._sign, dq, out=DQ)
            np.divide(DQ, k["dt"], out=V1)
            np.subtract(self._v_dt, V1, out=V1)  # velocity
            np.maximum(V1, self._neg_a_rev, out=V1)  # merged with the acceleration limits
            np.minimum(V1, self._a, out=V1)
            self.U[:] = V1
            self.ub[:] = V1[0]
            np.negative(V1[1], out=self.lb)
            self.path = "velocity"
            return self.lb, self.ub
        self.path = "full"
        np.multiply(self._sign, q, out=Q)
        np.multiply(self._sign, dq, out=DQ)
        np.multiply(k["dt"], DQ, out=Qn)
        Qn += Q  # Q + dt DQ
        np.subtract(self._lim, Qn, out=LQ)
        np.divide(DQ, k["dt"], out=V1)
        np.subtract(self._v_dt, V1, out=V1)  # velocity
        self._viability_into(DQ, LQ, V2)  # viability
        np.multiply(LQ, k["k_pos"], out=V3)  # position of the next sample
        U = self._a  # acceleration limits first
        for V in (V1, V2, V3):
            np.negative(U[::-1], out=NU)
            np.maximum(V, NU, out=V)
            np.minimum(V, U, out=V)
            U = V
        self.U[:] = U
        self.ub[:] = U[0]
        np.negative(U[1], out=self.lb)
        return self.lb, self.ub

    def is_fast(self, q: np.ndarray, dq: np.ndarray, qdq: np.ndarray | None = None) -> bool:
        """q_lo < q < q_hi and |dq| < v of the fast path, as |[q; dq] - mid| < half (few numpy calls)."""
        if self._fast_for is None or self._fast_for[2] is not self._fast_v or \
                self._fast_for[0] is not self._fast_lo or self._fast_for[1] is not self._fast_hi:
            self._fast_for = (self._fast_lo, self._fast_hi, self._fast_v)
            self._fast_mid[0] = 0.5 * (self._fast_lo + self._fast_hi)
            self._fast_half[0] = 0.5 * (self._fast_hi - self._fast_lo)
            self._fast_half[1] = self._fast_v
            self._vel_v[:] = self._fast_v + self.dt * self.ddq_max  # the velocity path's |dq| bound
        t = self._fast_tmp
        if qdq is None:
            t[0] = q
            t[1] = dq
            t -= self._fast_mid
        else:
            np.subtract(qdq, self._fast_mid, out=t)
        np.abs(t, out=t)
        return np.count_nonzero(t < self._fast_half) == t.size

    def is_viable(self, q: np.ndarray, dq: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Per joint: inside the limits and able to stop before them."""
        inside = (q >= self.q_min - tol) & (q <= self.q_max + tol) & (np.abs(dq) <= self.dq_max + tol)
        up = (dq <= 0) | (dq * dq <= 2 * self.ddq_max * (self.q_max - q) + tol)
        down = (dq >= 0) | (dq * dq <= 2 * self.ddq_max * (q - self.q_min) + tol)
        return inside & up & down


class WrenchLimit(Limit):
    """Box bounds of QP 24b: -f_max <= f <= f_max [N, N m] on the world wrench f, as eq. 1 writes them."""

    stage = QP_WRENCH

    def __init__(self, f_max):
        self.ub = np.asarray(f_max, dtype=float).copy()
        self.lb = -self.ub
        self._ineq = Inequalities(self.lb, self.ub)
        self._called = False

    def inequalities(self, ctx: LimitContext) -> Inequalities:
        """The constant box (unchanged from the second call on)."""
        self._ineq.unchanged = self._called
        self._called = True
        return self._ineq


class FrictionCone(Limit):
    """Eq. 9: U(mu) f <= 0, the 4-face pyramid of a single contact point [paper ref. 25].

    In the local contact frame L (tcp axes, normal = local z, pressing direction s = +-1 along it):
        +-f_x^L - mu s f_z^L <= 0,   +-f_y^L - mu s f_z^L <= 0.
    With f^L = R^T f (eq. 2) the constraint on the world wrench is G f <= 0, G = U_L blockdiag(R^T, R^T).
    As a :class:`Limit`: 4 rows of QP 24b while the tool's z is in contact, none otherwise.
    """

    stage, has_box, n_rows = QP_WRENCH, False, 4

    def __init__(self, mu: float):
        self.mu = float(mu)
        self.G = np.zeros((4, 6))
        self.h_u = np.zeros(4)
        self.h_l = np.full(4, -np.inf)
        self._U = np.zeros((4, 3))
        self._ineq = Inequalities(G=self.G, h=self.h_u)

    def inequalities(self, ctx: LimitContext) -> Inequalities | None:
        """The cone's rows for the contact along the tool's z (``ctx.contact_normal_sign``), else None."""
        if ctx.contact_normal_sign == 0.0:
            return None
        self.update(ctx.model.R, True, ctx.contact_normal_sign)
        return self._ineq

    def update(self, R: np.ndarray, active: bool, normal_sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(G, h_u) for this step; inactive -> G = 0, h_u = 1 (0 <= 1: the rows stay, the QP shape is fixed,
        and PIQP keeps a well-scaled slack, which it would not with an infinite bound)."""
        if not active:
            self.G[:] = 0.0
            self.h_u[:] = 1.0
            return self.G, self.h_u
        U = self._U
        m = -self.mu * normal_sign
        U[0] = (1.0, 0.0, m)
        U[1] = (-1.0, 0.0, m)
        U[2] = (0.0, 1.0, m)
        U[3] = (0.0, -1.0, m)
        self.G[:, :3] = U @ R.T
        self.h_u[:] = 0.0
        return self.G, self.h_u


class ToolSpeedLimit(Limit):
    """The tool tip's linear speed held below ``v_lim``, whatever pushes it (an operator's hand can drive
    the admittance of eq. 17 at F / C_d, well past what a person next to the robot should meet).

    With ``a`` the commanded joint acceleration of eq. 4 and ``a_ext`` = B^-1 J^T f_ope the one the
    operator's measured push adds, the tool tip's next velocity is
        v+ = v + dt (J_p (a + a_ext) + (Jdot dq)_p).
    When ||v+|| > v_lim, one linear row bounds its component along u = v+ / ||v+|| (the ball linearized
    where it is crossed):  dt u^T J_p a <= max(v_lim, u^T v - dt a_brake) - u^T (v + dt (J_p a_ext +
    (Jdot dq)_p)). A tool already faster than v_lim (from before the bound bit) is braked at ``a_brake``
    along u rather than asked to reach v_lim in one period.
    As a :class:`Limit`: that row on the command of eq. 4 when ||v+|| > v_lim, none otherwise.
    """

    stage, has_box, n_rows = COMMAND, False, 1

    def __init__(self, v_lim: float, a_brake: float, dt: float, n: int = 7):
        self.v_lim, self.a_brake, self.dt = float(v_lim), float(a_brake), float(dt)
        self._v_next = np.zeros(3)
        self._drift = np.zeros(3)  # v + dt (J_p a_ext + (Jdot dq)_p): v+ at a = 0
        self._tmp = np.zeros(3)
        self.row = np.zeros(n)
        self._h = np.zeros(1)
        self._ineq = Inequalities(G=self.row.reshape(1, n), h=self._h)

    def inequalities(self, ctx: LimitContext) -> Inequalities | None:
        """The row (``row`` a <= bound) where the command ``ctx.a`` makes the tool too fast, else None."""
        m = ctx.model
        if not self.exceeded(m.xdot, m.J, m.Jdqd, ctx.a, ctx.a_ext):
            return None
        self._h[0] = self.bound(m.xdot, m.J)
        return self._ineq

    def exceeded(self, xdot, J, Jdqd, a, a_ext) -> bool:
        """Predict v+ for ``a``; True when its norm exceeds v_lim (then :meth:`bound` gives the row)."""
        dt, drift, v_next = self.dt, self._drift, self._v_next
        Jp = J[:3]
        np.dot(Jp, a_ext, out=drift)
        drift += Jdqd[:3]
        drift *= dt
        drift += xdot[:3]
        np.dot(Jp, a, out=v_next)
        v_next *= dt
        v_next += drift
        return float(np.dot(v_next, v_next)) > self.v_lim * self.v_lim

    def bound(self, xdot, J) -> float:
        """After :meth:`exceeded` returned True: fills :attr:`row` (7) and returns its upper bound."""
        u = self._tmp
        np.multiply(self._v_next, 1.0 / float(np.linalg.norm(self._v_next)), out=u)
        np.dot(u, J[:3], out=self.row)
        self.row *= self.dt
        target = max(self.v_lim, float(np.dot(u, xdot[:3])) - self.dt * self.a_brake)
        return target - float(np.dot(u, self._drift))

    def project_box(self, a, lo, hi, bound: float) -> bool:
        """:func:`project_into_box_and_row` with this limit's :attr:`row`."""
        return project_into_box_and_row(a, lo, hi, self.row, bound)


def project_into_box_and_row(a, lo, hi, row, bound: float) -> bool:
    """The nearest a' to ``a`` (itself in the box) with lo <= a' <= hi and row^T a' <= bound, into ``a``
    (the QP of the joint-limit layer without its torque rows, solved exactly): by the KKT conditions
    a' = clip(a - lam row, lo, hi) for the lam >= 0 where row^T a' = bound. phi(lam) = row^T a'(lam)
    is piecewise linear, non-increasing and convex: coordinate i moves at -row_i until it reaches
    its bound at lam_i, so the slope is -(sum of row_i^2 over the coordinates still moving). The
    kinks are walked in order (7 scalars: plain floats beat numpy calls here). False when even the
    largest lam leaves the row unmet (a' is then the box corner that brakes the most)."""
    g, x, low, high = row.tolist(), a.tolist(), lo.tolist(), hi.tolist()
    phi = sum(gi * xi for gi, xi in zip(g, x, strict=True))
    if phi <= bound:
        return True
    stops, slope = [], 0.0  # (lam_i, row_i^2) of the coordinates that move
    for gi, xi, li, hi_ in zip(g, x, low, high, strict=True):
        if gi != 0.0:
            lam_i = (xi - li) / gi if gi > 0.0 else (xi - hi_) / gi
            if lam_i > 0.0:
                stops.append((lam_i, gi * gi))
                slope += gi * gi
    stops.sort()
    lam, met = 0.0, False
    for lam_i, g2 in stops:
        phi_i = phi - slope * (lam_i - lam)
        if phi_i <= bound:
            lam, met = lam + (phi - bound) / slope, True
            break
        phi, lam, slope = phi_i, lam_i, slope - g2
    else:
        lam = stops[-1][0] if stops else 0.0
    np.clip(a - lam * row, lo, hi, out=a)
    return met


def scale_into_bounds(qdd, lo, hi, J, JTpinv, out, work) -> None:
    """The commanded acceleration ``qdd`` within [lo, hi] without touching its nullspace part: qdd =
    a_n + a_r, a_n = N qdd (N = I - B^-1 J^T Lambda J, what moves the arm and not the tool) and
    a_r = B^-1 J^T Lambda J qdd (what moves the tool, or presses on what stops it; ``JTpinv`` = Lambda J
    B^-1, eq. 12); out = a_n + s a_r with the largest s in [0, 1] that meets the bounds on the joints
    a_n meets them on, then clipped (the joints whose bound a_n alone breaks). A joint-by-joint clip of
    a_r instead turns part of it into nullspace acceleration: with the tool held (a peg in its bore)
    the reaction cancels a_r and that part alone moves the elbow, at the joint speed limits under an
    unreachable target. ``work``: buffers (n, n, 6)."""
    a_r, a_n, t6 = work
    np.dot(J, qdd, out=t6)
    np.dot(JTpinv.T, t6, out=a_r)  # B^-1 J^T Lambda (J qdd)
    np.subtract(qdd, a_r, out=a_n)
    room = np.where(a_r > 0.0, hi - a_n, lo - a_n)
    with np.errstate(divide="ignore", invalid="ignore"):
        share = room / a_r  # < 0 where a_n alone is out of bounds; inf or nan where a_r = 0
    share = share[share >= 0.0]
    scale = min(1.0, float(share.min())) if share.size else 1.0
    np.multiply(a_r, scale, out=out)
    out += a_n
    np.maximum(out, lo, out=out)
    np.minimum(out, hi, out=out)
