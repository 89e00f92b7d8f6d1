"""The two QPs of eq. 24 on PIQP's dense solver, set up once and updated every step.

- :class:`AccelerationQP` (24a): min 1/2 qdd^T H qdd + c^T qdd,  lb <= qdd <= ub.
- :class:`WrenchQP` (24b):       min 1/2 f^T H f + c^T f,  -f_max <= f <= f_max,  G f <= h_u (eq. 9).
A solve that is not PIQP_SOLVED, or returns a non-finite x, reports ``ok = False`` (the controller then
falls back for that step) and the next step sets the solver up afresh.

Closed-form shortcut: H is positive definite, so when the unconstrained minimizer x = -H^-1 c (one Cholesky
solve) satisfies every bound and row, it is the unique solution and PIQP is not called (status
PIQP_SOLVED, 0 iterations; it agrees with PIQP's answer to PIQP's tolerance). A box-only QP whose
minimizer leaves the box gets a few primal-dual active-set steps, exact when they converge. Only when
neither gives the solution does PIQP solve the QP. ``closed_form = False`` disables both.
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
                 eps_rel: float = 1e-7):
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
        self._settings = (max_iter, eps_abs, eps_rel)
        self._solver = None
        self._neg_c = np.zeros(n)
        self._Gx = np.zeros(n_ineq)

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

    def solve(self) -> bool:
        """Solve with the current H, c, bounds (and G, h_u); True when solved (closed form or PIQP)."""
        t0 = time.perf_counter_ns()
        if self.closed_form and self._try_closed_form():
            self.status = _SOLVED
            self.iterations = 0
            self.solve_us = (time.perf_counter_ns() - t0) * 1e-3
            return True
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
        if not ok:
            self.failures += 1
            self._solver = None  # no warm start from a failed solve
        self.solve_us = (time.perf_counter_ns() - t0) * 1e-3
        return ok

    def reset(self) -> None:
        self._solver = None


class AccelerationQP(BoxQP):
    """QP 24a in qdd in R^7: H = sum of the IK, JC, posture and Tikhonov terms; lb/ub from Del Prete."""

    def __init__(self, n: int = 7, **kw):
        super().__init__(n, 0, **kw)


class WrenchQP(BoxQP):
    """QP 24b in f in R^6: H = w2 + w3 + Tikhonov; box +-f_max; with ``cone``, the 4 friction-cone rows of
    eq. 9 (the controller keeps one box-only instance for free motion and one with the cone for contact,
    each set up once: the box-only solve is ~25 % faster)."""

    def __init__(self, cone: bool = True, **kw):
        super().__init__(6, 4 if cone else 0, **kw)


class TorqueLimitQP(BoxQP):
    """Joint-limit layer with torque limits, solved only when the clipped command saturates a motor:
        min 1/2 ||a - a_cmd||^2   s.t.  lb <= a <= ub (Del Prete),  -tau_max <= B a + h + g <= tau_max.
    Clipping the torque alone would change every joint's acceleration through B^-1 and could break the
    Del Prete bounds; this finds the nearest acceleration that respects both."""

    closed_form = False  # only called when the unconstrained answer a_cmd saturates a motor

    def __init__(self, n: int = 7, **kw):
        super().__init__(n, n, **kw)
        self._two_sided = True
        self.H[:] = np.eye(n)

    def project(self, a_cmd, lb, ub, B, nle, tau_max) -> bool:
        np.negative(a_cmd, out=self.c)
        self.x_l[:] = lb
        self.x_u[:] = ub
        self.G[:] = B
        np.subtract(-tau_max, nle, out=self.h_l)
        np.subtract(tau_max, nle, out=self.h_u)
        return self.solve()
