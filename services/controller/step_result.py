"""What one control step of :class:`~services.controller.controller.QPController` returns."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(slots=True)
class StepResult:
    """Everything one step produced (all arrays are fresh copies)."""

    tau: np.ndarray  # (7) commanded joint torque [N m], within +-tau_max
    qdd_star: np.ndarray  # (7) solution of QP 24a [rad/s^2]
    f_star: np.ndarray  # (6) solution of QP 24b, W axes at the tcp [N, N m]
    e_x_L: np.ndarray  # (6) pose error x_d (-) x in L (eq. 25)
    f_env_L: np.ndarray  # (6) environment wrench on the tool, in L
    f_ope_L: np.ndarray  # (6) operator wrench f_ext - f_env, in L
    xdot_L: np.ndarray  # (6) tcp twist in L
    weights_L: np.ndarray  # (6x3) weights used (after the activation and the safe blend)
    f_d_L: np.ndarray  # (6) contact-force magnitudes used
    weights_W_diag: np.ndarray  # (3x6) diagonals of w1, w2, w3 in W (eq. 8)
    f_ctc: np.ndarray  # (6) FC reference of eq. 20, W
    power: float  # f_ctc^T xdot [W] (Theorem 4 needs <= 0)
    power_violations: int  # steps so far with power > power_tol
    solve_us_a: float  # QP 24a wall time [us]
    solve_us_b: float  # QP 24b wall time [us]
    step_us: float  # whole step [us]
    status_a: str
    status_b: str
    fallback: bool  # this step's torque is the fallback (gravity compensation + damping)
    fallbacks: int  # fallback steps so far
    safe_share: float  # share of the safe weights in [0, 1] (> 0: agents missing or stale)
    dominant: np.ndarray  # (6) int, per L axis: 0 IK, 1 AC, 2 FC (argmax of the weights)
    torque_saturated: bool  # the torque limit clipped this step
    accel_clipped: bool  # the joint limit layer clipped the total commanded qdd this step
    speed_limited: bool  # the tool-speed row of the joint-limit layer bound this step
