"""Task weights (paper section III-A): per-axis local weights, the diagonals of their rotation to W
(eq. 8), and the smooth blend toward the safe weights when the agents are stale.

Layout: ``weights_L`` is 6x3, row = local axis (x y z rx ry rz), column = task (w1 IK, w2 AC, w3 FC);
each row sums to 1. ``f_d_L`` (6) are the agents' contact-force magnitudes, in [0, bar f_d] (eq. 21).
"""

from __future__ import annotations

import numpy as np

IK, AC, FC = 0, 1, 2
TASK_NAMES = ("IK", "AC", "FC")
SAFE_WEIGHTS_L = np.tile(np.array([1.0, 0.0, 0.0]), (6, 1))


def law_off_level(sigma_w: float) -> float:
    """The weight the agents' law (eq. 29) gives a task that is fully off while another is fully on:
    the softmax of w̆ = (-σ_w/2, σ_w/2, -σ_w/2) at its integrator bounds, e^-σ_w / (1 + 2 e^-σ_w)
    (0.00247 for the paper's σ_w = 6). The paper calls this level "complete deactivation"."""
    z = float(np.exp(-sigma_w))
    return z / (1.0 + 2.0 * z)


def activation_level(cfg) -> float:
    """The share below which a task is off (``controller.task_off_share``, never below the law's own off
    level; 0 when the share is 0: the law's softmax as sent). One value for the controller and the
    training model."""
    share = cfg.controller.task_off_share
    return max(share, law_off_level(cfg.agents.sigma_w)) if share > 0 else 0.0


def task_activation(weights, off_level: float):
    """The law's weights as the tasks' activations: ``max(w - off_level, 0)`` renormalized per axis.

    The law's softmax never reaches 0: a task it has switched off keeps 0.00247 (see
    :func:`law_off_level`), and an IK task at that share still pulls an admittance-guided tool back by
    Lambda_d w1 K_p e (1.3 N at 12 cm); during a transition, at w2 = 0.9, w1 ~ 0.08 of K_p e outweighs the
    admittance. This map makes a share at or below ``off_level`` (:func:`activation_level`) exactly off
    and keeps the rest in proportion: each row stays on the simplex (its sum is >= 1/3 - off_level > 0
    before the renormalization), the map is continuous (the weights stay C0, paper III-A), and a blend
    such as (0.5, 0.5, 0) is unchanged. Works on numpy arrays and torch tensors alike (last axis)."""
    a = (weights - off_level * (1.0 + 1e-9)).clip(min=0.0)  # "at the off level" up to rounding
    return a / (a[..., 0:1] + a[..., 1:2] + a[..., 2:3])


def world_weight_diagonals(R: np.ndarray, w_blocks_L: np.ndarray, RR: np.ndarray | None = None) -> np.ndarray:
    """The diagonals (3x6: w1, w2, w3) of the world weights of eq. 8, w = D diag(w^L) D^T with
    D = blockdiag(R, R) (eq. 3), R = W_R_L = W_R_E: per 3-block, diag(R diag(d) R^T)_j = sum_k R_jk^2 d_k,
    i.e. (R * R) d. ``w_blocks_L`` (6x3): rows (task, block) of the local diagonals, weights_L.T.reshape(6, 3)
    (:attr:`StackedTasks.wT6 <services.controller.stacked_tasks.StackedTasks.wT6>`); ``RR``: a 3x3 buffer.

    The full w is block-diagonal, symmetric and PSD, with the same trace per block as w^L (the per-axis
    sums of the three tasks are preserved: sum_i w_i = D I D^T = I). The controller never forms it: the
    QPs use w through J^T w J = J_L^T diag(w^L) J_L with J_L = D^T J (StackedTasks), and only these
    diagonals are reported (StepResult.weights_W_diag)."""
    RR = np.multiply(R, R, out=RR)
    return np.dot(w_blocks_L, RR.T).reshape(3, 6)


class WeightBlender:
    """Blend between the agents' output and the safe weights (IK on every axis, f_d = 0).

    ``beta`` in [0, 1] is the share of the safe weights; it ramps linearly toward 1 while the agent output is
    missing or stale and back toward 0 when it is fresh, going 0 -> 1 in ``tau`` seconds. The result is a
    convex combination, so each row stays on the simplex and the weights stay C0 (paper III-A).
    It starts fully safe (beta = 1): until the agents answer, only IK acts.
    """

    def __init__(self, dt: float, tau: float):
        self.dt, self.tau = dt, tau
        self.rate = dt / tau
        self.beta = 1.0
        self.last_w = SAFE_WEIGHTS_L.copy()
        self.last_fd = np.zeros(6)
        self.weights_L = SAFE_WEIGHTS_L.copy()
        self.f_d_L = np.zeros(6)
        self.changed = True  # the last step() changed weights_L or f_d_L (False: same values as before)
        self._state = None  # (beta, last_w, last_fd) the outputs were computed from

    def reset(self) -> None:
        self.__init__(self.dt, self.tau)

    def step(self, weights_L: np.ndarray | None, f_d_L: np.ndarray | None,
             fresh: bool) -> tuple[np.ndarray, np.ndarray]:
        """Advance one control period; return the weights (6x3) and f_d^L (6) to use."""
        if weights_L is not None and fresh:
            self.last_w = weights_L
            self.last_fd = f_d_L if f_d_L is not None else np.zeros(6)
            self.beta = max(0.0, self.beta - self.rate)
        else:
            self.beta = min(1.0, self.beta + self.rate)
        b = self.beta
        state = self._state
        if state is not None and state[0] == b and state[1] is self.last_w and state[2] is self.last_fd:
            self.changed = False  # same inputs (treated as immutable) and the same beta: same outputs
            return self.weights_L, self.f_d_L
        self._state = (b, self.last_w, self.last_fd)
        self.changed = True
        if b == 0.0:
            self.weights_L[:] = self.last_w
            self.f_d_L[:] = self.last_fd
        else:
            np.multiply(self.last_w, 1.0 - b, out=self.weights_L)
            self.weights_L[:, IK] += b
            np.multiply(self.last_fd, 1.0 - b, out=self.f_d_L)
        return self.weights_L, self.f_d_L

    @property
    def safe(self) -> bool:
        """True while the safe weights have any share."""
        return self.beta > 0.0
