"""The two QPs of eq. 24 on PIQP's dense solver, set up once and updated every step.

- :class:`AccelerationQP` (24a): min 1/2 qdd^T H qdd + c^T qdd,  lb <= qdd <= ub.
- :class:`WrenchQP` (24b):       min 1/2 f^T H f + c^T f,  -f_max <= f <= f_max,  G f <= h_u (eq. 9).
A solve that is not PIQP_SOLVED, or returns a non-finite x, reports ``ok = False`` (the controller then
falls back for that step) and the next step sets the solver up afresh.

Closed-form shortcut: H is positive definite, so when the unconstrained minimizer x = -H^-1 c (one Cholesky
solve) satisfies every bound and row, it is the unique solution and PIQP is not called (status
PIQP_SOLVED, 0 iterations; it agrees with PIQP's answer to PIQP's tolerance). A box-only QP whose
minimizer leaves the box gets a few primal-dual active-set steps (Hintermueller, Ito, Kunisch, SIAM J.
Optim. 2003), warm-started from the last step's active set: each holds the active bounds and solves the
rest by one Cholesky solve; when the KKT conditions hold (x in the box, multipliers of the right sign) x
is the unique solution (``iterations`` = the number of those solves; PIQP's iterations when PIQP solved
it). Only when neither gives the solution does PIQP solve the QP. ``closed_form = False`` disables both.
"""

from __future__ import annotations

import math
import time

import numpy as np
import piqp

try:  # LAPACK's Cholesky solve (the closed-form shortcut of BoxQP.solve)
    from scipy.linalg.lapack import dposv as _dposv
except ImportError:  # pragma: no cover - scipy is optional
    _dposv = None

_SOLVED = piqp.PIQP_SOLVED
_sum = np.add.reduce


class BoxQP:
    """A dense QP with box bounds and optional inequality rows, on one piqp.DenseSolver."""

    closed_form = _dposv is not None  # try x = -H^-1 c first (see the module docstring)

    def __init__(self, n: int, n_ineq: int = 0, max_iter: int = 50, eps_abs: float = 1e-7,
                 eps_rel: float = 1e-7, active_set_iter: int = 8):
        self.n, self.n_ineq = n, n_ineq
        self.H = np.zeros((n, n))  # C order, symmetric: H.T is the F-ordered view PIQP wants
        self.c = np.zeros(n)
        self.x_l = np.full(n, -np.inf)
        self.x_u = np.full(n, np.inf)
        self.G = np.zeros((n_ineq, n), order="F") if n_ineq else None
        self.h_u = np.full(n_ineq, np.inf) if n_ineq else None
        self.h_l = np.full(n_ineq, -np.inf) if n_ineq else None
        self._two_sided = False
        self.x = np.zeros(n)
        self.status = piqp.PIQP_UNSOLVED
        self.iterations = 0
        self.solve_us = 0.0
        self.failures = 0
        self.piqp_solves = 0  # solves that needed PIQP (neither the closed form nor the active-set steps)
        self._settings = (max_iter, eps_abs, eps_rel)
        self._solver = None
        self._neg_c = np.zeros(n)
        self._Gx = np.zeros(n_ineq)
        # active-set steps (box-only): bounds held at lower / upper, and the masked system of those sets
        self.active_set_iter = int(active_set_iter)  # updates of the warm set before PIQP
        self.unconstrained = None  # a callable(out) writing -H^-1 c into out in closed form (else Cholesky)
        self._lo = np.zeros(n, dtype=bool)
        self._up = np.zeros(n, dtype=bool)
        self._held = np.zeros(n, dtype=bool)
        self._n_held = 0
        self._free = np.ones(n)  # 1.0 where free
        self._free_col = self._free.reshape(n, 1)
        self._sgn = np.zeros(n)  # +1 held at lower, -1 at upper: the multiplier sign the KKT check wants
        self._SG = np.zeros((n, n))  # sgn per row of H (the multiplier rows of the KKT test)
        self._n_both = 0  # held at both bounds (pinned: x_l = x_u)
        self._FF = np.ones((n, n))  # free x free mask of H
        self._M = np.zeros((n, n))
        self._M_diag = self._M.reshape(-1)[:: n + 1]
        self._xa = np.zeros(n)  # the held values (0 where free)
        self._xe = np.ones(n + 1)  # [x; 1]: the solves write x into its head (the rhs buffer)
        self._rhs = self._xe[:n]
        # The KKT test as one product y = K [x; 1] >= thr:  rows [sgn H | sgn c] (multipliers of the held
        # bounds, 0 where free: >= -tol), [I | -x_l] and [-I | x_u] (inside the box: >= 0).
        self._K = np.zeros((3 * n, n + 1))
        self._K[n:2 * n, :n] = np.eye(n)
        self._K[2 * n:, :n] = -np.eye(n)
        self._K_mult, self._K_multc = self._K[:n, :n], self._K[:n, n]
        self._K_box, self._K_lo, self._K_up = self._K[n:], self._K[n:2 * n, n], self._K[2 * n:, n]
        self._thr = np.zeros(3 * n)
        self._thr[:n] = -1e-9  # on the multipliers [units of H x]: rounding only
        self._y = np.zeros(3 * n)
        self._y_mult, self._y_box = self._y[:n], self._y[n:]
        self._y_lo, self._y_up = self._y[n:2 * n], self._y[2 * n:]
        self._thr_mult, self._thr_box = self._thr[:n], self._thr[n:]
        self._new_lo = np.zeros(n, dtype=bool)
        self._new_up = np.zeros(n, dtype=bool)
        # xa and the box rows of K are kept while the held sets and the bounds stay: opt-in (track_bounds),
        # for an owner that writes the bounds only through set_bounds (a direct write would not be seen)
        self.track_bounds = False
        self._xa_valid = self._box_valid = False

    def _new_solver(self) -> None:
        solver = piqp.DenseSolver()
        s = solver.settings
        s.max_iter, s.eps_abs, s.eps_rel = self._settings
        s.verbose = False
        s.compute_timings = False
        solver.setup(self.H.T, self.c, None, None, self.G, self.h_l, self.h_u, self.x_l, self.x_u)
        self._solver = solver

    def _try_closed_form(self) -> bool:
        """x = -H^-1 c if it is feasible (then it is the solution); False otherwise (x untouched)."""
        np.negative(self.c, out=self._neg_c)
        _, x, info = _dposv(self.H.T, self._neg_c)  # H symmetric: H.T is the F-ordered view
        if info != 0:
            return False
        n, m = self.n, self.n_ineq  # count what holds: a NaN anywhere never passes
        if np.count_nonzero(x >= self.x_l) + np.count_nonzero(x <= self.x_u) != 2 * n \
                or not math.isfinite(_sum(x)):
            return False
        if m:
            Gx = self._Gx
            np.dot(self.G, x, out=Gx)
            if np.count_nonzero(Gx <= self.h_u) != m:
                return False
            if self._two_sided and np.count_nonzero(Gx >= self.h_l) != m:
                return False
        self.x[:] = x
        return True

    def set_bounds(self, lb: np.ndarray, ub: np.ndarray) -> None:
        """x_l, x_u = lb, ub (the way to change them when ``track_bounds`` is set)."""
        self.x_l[:] = lb
        self.x_u[:] = ub
        self._xa_valid = self._box_valid = False

    def _set_active(self, lo: np.ndarray, up: np.ndarray) -> None:
        """Hold the bounds of ``lo`` / ``up`` (boolean masks) in the next active-set step."""
        self._xa_valid = False
        self._lo[:] = lo
        self._up[:] = up
        np.logical_or(lo, up, out=self._held)
        self._n_held = int(np.count_nonzero(self._held))
        np.subtract(1.0, self._held, out=self._free)
        np.multiply(self._free_col, self._free, out=self._FF)
        np.subtract(self._lo, self._up, out=self._sgn, dtype=float)
        self._SG[:] = self._sgn.reshape(-1, 1)
        self._n_both = int(np.count_nonzero(self._lo & self._up))

    def _try_active_set(self) -> bool:
        """Primal-dual active-set steps on a box-only QP from the warm set (see the module docstring):
        x = argmin with the held bounds fixed; done when x is in the box and every held bound has a
        multiplier of the right sign (then x is the unique solution); otherwise the sets are updated,
        at most ``active_set_iter`` times. False: not found (x untouched)."""
        H, c, x_l, x_u, n = self.H, self.c, self.x_l, self.x_u, self.n
        xa, rhs, y = self._xa, self._rhs, self._y
        tracked = self.track_bounds
        if not (self._box_valid and tracked):  # the box rows of the KKT test
            np.negative(x_l, out=self._K_lo)
            self._K_up[:] = x_u
            self._box_valid = True
        if self._n_both:  # held at both bounds: only while the interval is one point (its multiplier is free)
            stale = self._lo & self._up & (x_l < x_u)
            if stale.any():
                self._set_active(self._lo & ~stale, self._up & ~stale)
        for k in range(self.active_set_iter + 1):
            held = self._n_held
            if held:  # [H_FF 0; 0 I] x = [-c_F - H_FA x_A; x_A]
                if not (self._xa_valid and tracked):  # the held values
                    xa.fill(0.0)
                    np.copyto(xa, x_l, where=self._lo)
                    np.copyto(xa, x_u, where=self._up)
                    self._xa_valid = True
                np.dot(H, xa, out=rhs)
                rhs += c
                np.multiply(rhs, self._free, out=rhs)
                np.subtract(xa, rhs, out=rhs)
                M = self._M
                np.multiply(H, self._FF, out=M)
                self._M_diag += self._held
                _, x, info = _dposv(M.T, rhs, overwrite_a=1, overwrite_b=1)  # M symmetric, factored in place
            elif self.unconstrained is not None:
                self.unconstrained(rhs)
                x, info = rhs, 0
            else:
                np.negative(c, out=rhs)
                _, x, info = _dposv(H.T, rhs, overwrite_b=1)  # H symmetric: H.T is the F-ordered view
            if info != 0:
                return False
            if x is not rhs:
                rhs[:] = x
            # the KKT test in one product (NaN or inf in x never passes: some row is NaN or -inf)
            if held:
                np.multiply(H, self._SG, out=self._K_mult)
                np.multiply(c, self._sgn, out=self._K_multc)
                np.dot(self._K, self._xe, out=y)
                ok = np.count_nonzero(y >= self._thr) == 3 * n
            else:
                np.dot(self._K_box, self._xe, out=self._y_box)
                ok = np.count_nonzero(self._y_box >= self._thr_box) == 2 * n
            if ok:
                self.x[:] = rhs
                self.iterations = k + 1 if held else 0
                return True
            if k == self.active_set_iter:
                return False
            # the semismooth Newton update: hold what left the box, release held bounds pulling inward
            lo, up = self._new_lo, self._new_up
            np.less(self._y_lo, 0.0, out=lo)  # x < x_l
            np.less(self._y_up, 0.0, out=up)  # x > x_u
            if held:  # sgn g >= -tol: the multiplier still holds it
                keep = self._y_mult >= self._thr_mult
                lo |= self._lo & keep
                up |= self._up & keep
            pinned = x_l >= x_u  # an interval of one point (a joint that must brake at the maximum):
            lo |= pinned  # held at both bounds, its multiplier may have either sign
            up |= pinned
            if np.array_equal(lo, self._lo) and np.array_equal(up, self._up):
                return False  # no change: not converging (rounding)
            self._set_active(lo, up)
        return False

    def solve(self) -> bool:
        """Solve with the current H, c, bounds (and G, h_u); True when solved (closed form, active-set
        steps, or PIQP)."""
        t0 = time.perf_counter_ns()
        if self.closed_form:
            if self.n_ineq:
                done = self._try_closed_form()
                if done:
                    self.iterations = 0
            else:
                done = self._try_active_set()
            if done:
                self.status = _SOLVED
                self.solve_us = (time.perf_counter_ns() - t0) * 1e-3
                return True
        self.piqp_solves += 1
        if self._solver is None:
            self._new_solver()
        elif self._two_sided:
            self._solver.update(P=self.H.T, c=self.c, G=self.G, h_l=self.h_l, h_u=self.h_u,
                                x_l=self.x_l, x_u=self.x_u)
        elif self.n_ineq:
            self._solver.update(P=self.H.T, c=self.c, G=self.G, h_u=self.h_u,
                                x_l=self.x_l, x_u=self.x_u)
        else:
            self._solver.update(P=self.H.T, c=self.c, x_l=self.x_l, x_u=self.x_u)
        status = self._solver.solve()
        result = self._solver.result
        self.status = status
        self.iterations = result.info.iter
        ok = status == _SOLVED
        if ok:
            self.x[:] = result.x
            ok = math.isfinite(self.x.sum())  # NaN or inf anywhere makes the sum non-finite
            if ok and self.closed_form and not self.n_ineq:  # warm set of the next active-set steps
                span = 1e-6 * (1.0 + np.abs(self.x))
                self._set_active(self.x <= self.x_l + span, self.x >= self.x_u - span)
        if not ok:
            self.failures += 1
            self._solver = None  # no warm start from a failed solve
        self.solve_us = (time.perf_counter_ns() - t0) * 1e-3
        return ok

    def reset(self) -> None:
        self._solver = None
        self._set_active(self._held & False, self._held & False)


class AccelerationQP(BoxQP):
    """QP 24a in qdd in R^7: H = sum of the IK, JC, posture and Tikhonov terms; lb/ub from Del Prete."""

    def __init__(self, n: int = 7, **kw):
        super().__init__(n, 0, **kw)


class WrenchQP(BoxQP):
    """QP 24b in f in R^6: H = w2 + w3 + Tikhonov; box +-f_max; with ``cone``, the 4 friction-cone rows of
    eq. 9, or with ``rows``, that many rows of its limits (the controller keeps one box-only instance for
    free motion and one with the rows for contact, each set up once: the box-only solve is ~25 % faster).
    Its H = D diag(d) D^T is inverted in closed form: the controller sets ``unconstrained`` of the
    box-only one to ``StackedTasks.wrench_minimizer``."""

    def __init__(self, cone: bool = True, rows: int | None = None, **kw):
        super().__init__(6, (4 if cone else 0) if rows is None else rows, **kw)


class TorqueLimitQP(BoxQP):
    """Joint-limit layer with torque limits (and, with ``speed_row``, the tool-speed row), solved only when
    the clipped command saturates a motor or would drive the tool tip too fast:
        min 1/2 ||a - a_cmd||^2   s.t.  lb <= a <= ub (Del Prete),  -tau_max <= B a + h + g <= tau_max,
                                        g_v^T a <= h_v (:class:`~services.controller.limits.ToolSpeedLimit`).
    Clipping the torque alone would change every joint's acceleration through B^-1 and could break the
    Del Prete bounds; this finds the nearest acceleration that respects them all. The controller keeps
    one instance with the speed row and one without (a row left free would need an infinite bound, which
    PIQP drops with a warning, or a huge finite one, which spoils its scaling)."""

    closed_form = False  # only called when the unconstrained answer a_cmd saturates a motor

    def __init__(self, n: int = 7, speed_row: bool = False, **kw):
        super().__init__(n, n + 1 if speed_row else n, **kw)
        self._two_sided = True
        self.H[:] = np.eye(n)

    def project(self, a_cmd, lb, ub, B, nle, tau_max, speed_row=None, speed_bound: float = 0.0) -> bool:
        n = self.n
        np.negative(a_cmd, out=self.c)
        self.x_l[:] = lb
        self.x_u[:] = ub
        self.G[:n] = B
        np.subtract(-tau_max, nle, out=self.h_l[:n])
        np.subtract(tau_max, nle, out=self.h_u[:n])
        if self.n_ineq > n:
            self.G[n] = speed_row
            self.h_u[n] = speed_bound
        return self.solve()
