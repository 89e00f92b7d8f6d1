"""Constraints of QP 24 (paper section III-B), each a small class giving its bounds.

- :class:`JointAccelerationLimit`: the q-ddot bounds of QP 24a from joint position, velocity and
  acceleration limits by the invariance (viability) method of Del Prete, RA-L 2018 (paper ref. [26]).
- :class:`WrenchLimit`: the box bounds of QP 24b (paper: +-20 N, +-5 N m).
- :class:`FrictionCone`: the linearized friction cone U(mu) f <= 0 of eq. 9, in the local contact frame.
"""

from __future__ import annotations

import numpy as np


def _restrict(lb: np.ndarray, ub: np.ndarray, lb2: np.ndarray, ub2: np.ndarray) -> None:
    """Intersect [lb, ub] with [lb2, ub2] in place, keeping [lb, ub] (higher priority) when they conflict:
    the result is the point of [lb, ub] nearest to [lb2, ub2]."""
    np.clip(lb2, lb, ub, out=lb2)
    np.clip(ub2, lb, ub, out=ub2)
    lb[:] = lb2
    ub[:] = ub2


class JointAccelerationLimit:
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
    """

    def __init__(self, q_min, q_max, dq_max, ddq_max, dt: float):
        self.q_min = np.asarray(q_min, dtype=float)
        self.q_max = np.asarray(q_max, dtype=float)
        self.dq_max = np.asarray(dq_max, dtype=float)
        self.ddq_max = np.asarray(ddq_max, dtype=float)
        self.dt = float(dt)
        n = self.q_min.size
        self.lb = np.zeros(n)
        self.ub = np.zeros(n)
        self._l2 = np.zeros(n)
        self._u2 = np.zeros(n)

    def viability_bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lb, ub) of the viability family (Del Prete's closed form, vectorized over joints)."""
        dt, a_max = self.dt, self.ddq_max
        two_a = 2.0 * dt * dt
        q_next0 = q + dt * dq
        stop = -dq / dt
        b = 2.0 * dt * dq + a_max * dt * dt
        c = dq * dq - 2.0 * a_max * (self.q_max - q_next0)
        delta = b * b - 2.0 * two_a * c
        ub = np.where(delta >= 0.0, (-b + np.sqrt(np.maximum(delta, 0.0))) / two_a, stop)
        b = 2.0 * dt * dq - a_max * dt * dt
        c = dq * dq - 2.0 * a_max * (q_next0 - self.q_min)
        delta = b * b - 2.0 * two_a * c
        lb = np.where(delta >= 0.0, (-b - np.sqrt(np.maximum(delta, 0.0))) / two_a, stop)
        return np.minimum(lb, stop), np.maximum(ub, stop)

    def bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lb, ub) of qdd for the state (q, dq); the arrays are reused between calls."""
        dt = self.dt
        lb, ub, l2, u2 = self.lb, self.ub, self._l2, self._u2
        np.negative(self.ddq_max, out=lb)
        ub[:] = self.ddq_max
        # velocity
        np.subtract(-self.dq_max, dq, out=l2)
        l2 /= dt
        np.subtract(self.dq_max, dq, out=u2)
        u2 /= dt
        _restrict(lb, ub, l2, u2)
        # viability
        vl, vu = self.viability_bounds(q, dq)
        _restrict(lb, ub, vl, vu)
        # position of the next sample
        k = 2.0 / (dt * dt)
        q_next0 = q + dt * dq
        np.subtract(self.q_min, q_next0, out=l2)
        l2 *= k
        np.subtract(self.q_max, q_next0, out=u2)
        u2 *= k
        _restrict(lb, ub, l2, u2)
        return lb, ub

    def is_viable(self, q: np.ndarray, dq: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Per joint: inside the limits and able to stop before them."""
        inside = (q >= self.q_min - tol) & (q <= self.q_max + tol) & (np.abs(dq) <= self.dq_max + tol)
        up = (dq <= 0) | (dq * dq <= 2 * self.ddq_max * (self.q_max - q) + tol)
        down = (dq >= 0) | (dq * dq <= 2 * self.ddq_max * (q - self.q_min) + tol)
        return inside & up & down


class WrenchLimit:
    """Box bounds of QP 24b: -f_max <= f <= f_max [N, N m] on the world wrench f, as eq. 1 writes them."""

    def __init__(self, f_max):
        self.ub = np.asarray(f_max, dtype=float).copy()
        self.lb = -self.ub

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.lb, self.ub


class FrictionCone:
    """Eq. 9: U(mu) f <= 0, the 4-face pyramid of a single contact point [paper ref. 25].

    In the local contact frame L (tcp axes, normal = local z, pressing direction s = +-1 along it):
        +-f_x^L - mu s f_z^L <= 0,   +-f_y^L - mu s f_z^L <= 0.
    With f^L = R^T f (eq. 2) the constraint on the world wrench is G f <= 0, G = U_L blockdiag(R^T, R^T).
    """

    def __init__(self, mu: float):
        self.mu = float(mu)
        self.G = np.zeros((4, 6))
        self.h_u = np.zeros(4)
        self.h_l = np.full(4, -np.inf)
        self._U = np.zeros((4, 3))

    def update(self, R: np.ndarray, active: bool, normal_sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """(G, h_u) for this step; inactive -> G = 0, h_u = +inf (the rows stay, the QP shape is fixed)."""
        if not active:
            self.G[:] = 0.0
            self.h_u[:] = np.inf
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
