"""Eq. 35's physics sub-steps and its scenario forces, compiled (numba): one loop over environments.

:class:`training.pointmass.PointMassBatch` runs ``clock.agent_decimation`` sub-steps of eq. 35 per
agent step, each with the wall's and the hand's forces.  As numpy operations on ``[N]`` arrays
that was about twenty array operations per sub-step, two hundred per agent step, whatever ``N``:
the largest share of a training iteration's time.  Compiled, each environment's sub-steps are a
loop of scalar arithmetic.  The arithmetic is the same, operation for operation and in the same
order, as the numpy form (no fast-math, no fused multiply-add), so the trajectories are the same
bits; ``tests/training/test_numpy_env.py`` checks them against the plain numpy peer.

Forces (the geometry of :mod:`training.pointmass`): the wall ``f_env = -k (x - x_w) - c ẋ`` while
penetrated; the hand ``f_ope = k_h (x_h - x) + c_h (ẋ_h - ẋ)``, ``x_h`` ramping ``d`` from the grab
point over ``hand_ramp_s``, while the hand holds (``hand_on`` and ``τ ≥ t_grab``); plus a constant
``push`` per environment (zero in every scenario: hand-made test situations).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Scene(NamedTuple):
    """The scenario's force model for ``N`` environments: ``[N]`` arrays, then the scalars."""

    xw: np.ndarray          # wall position [m]
    kw: np.ndarray          # wall stiffness [N/m]
    hand_on: np.ndarray     # bool: a hand is (or will be, at hand_t0) on the tool this segment
    hand_t0: np.ndarray     # [s] into the segment the hand grabs
    hand_x0: np.ndarray     # [m] where it grabbed
    hand_d: np.ndarray      # [m] how far it pulls (signed)
    hand_k: np.ndarray      # grip stiffness [N/m]
    push: np.ndarray        # constant extra operator force [N]
    wall_c: float           # wall damping while penetrated [N s/m]
    hand_c: float           # grip damping [N s/m]
    ramp_s: float           # the hand reaches its pull distance in [s]


class Gains(NamedTuple):
    """Eq. 35's constants: the mass and the deployed controller's per-axis gains."""

    m: float                # Λ
    kp: float               # K_p
    kv: float               # K_v
    c_f: float              # FC's damping
    ratio: float            # Λ / Λ_d
    c_d: float              # C_d
    contact_force: float    # the controller's contact threshold [N] (FC's direction, ``latch``)


@njit(cache=True)
def _force_at(i, x, v, tau, xw, kw, hand_on, hand_t0, hand_x0, hand_d, hand_k, push, wall_c, hand_c,
              ramp_s):
    """``(f_env, f_ope)`` of environment ``i`` at ``(x, v)``, ``tau`` [s] into its segment."""
    pen = x - xw[i]
    f_env = -kw[i] * pen - wall_c * v if pen > 0 else 0.0
    held = tau - hand_t0[i]                 # [s] since the hand grabbed (< 0: not yet)
    if hand_on[i] and held >= 0:
        ramp = min(max(held / ramp_s, 0.0), 1.0)
        vh = 1.0 / ramp_s if held < ramp_s else 0.0
        xh = hand_x0[i] + hand_d[i] * ramp
        f_ope = hand_k[i] * (xh - x) + hand_c * (hand_d[i] * vh - v)
        return f_env, (f_ope + push[i] if push[i] != 0.0 else f_ope)   # no push: f_ope's own bits
    return f_env, push[i]


@njit(cache=True)
def _forces(x, v, tau, xw, kw, hand_on, hand_t0, hand_x0, hand_d, hand_k, push, wall_c, hand_c, ramp_s):
    n = x.shape[0]
    f_env, f_ope = np.empty(n), np.empty(n)
    for i in range(n):
        f_env[i], f_ope[i] = _force_at(i, x[i], v[i], tau, xw, kw, hand_on, hand_t0, hand_x0, hand_d,
                                       hand_k, push, wall_c, hand_c, ramp_s)
    return f_env, f_ope


@njit(cache=True)
def _substeps(x, v, xd, fd, w, press, latch, tau0, dt, substeps, m, kp, kv, c_f, ratio, c_d, contact_force,
              xw, kw, hand_on, hand_t0, hand_x0, hand_d, hand_k, push, wall_c, hand_c, ramp_s):
    n = x.shape[0]
    x_out, v_out = np.empty(n), np.empty(n)
    for i in range(n):
        # the factors constant over the sub-steps, formed once, as the sum forms them first
        ik, ac_f, ac_v = w[i, 0] * m, w[i, 1] * (ratio - 1.0), w[i, 1] * ratio * c_d
        xi, vi, xdi, fdi = x[i], v[i], xd[i], fd[i]
        w3 = w[i, 2] * press[i]                             # FC's direction s (1.0: w3's own bits)
        for j in range(substeps):
            f_env, f_ope = _force_at(i, xi, vi, tau0 + j * dt, xw, kw, hand_on, hand_t0, hand_x0, hand_d,
                                     hand_k, push, wall_c, hand_c, ramp_s)
            if latch[i] and -f_env > contact_force:          # a sensed contact sets s (against it: +1)
                press[i], latch[i] = 1.0, False
                w3 = w[i, 2]
            f_ext = f_env + f_ope
            u = ik * (kp * (xdi - xi) - kv * vi) + ac_f * f_ext - ac_v * vi + w3 * (fdi - c_f * vi)
            vi = vi + dt * (f_ext + u) / m                  # semi-implicit Euler
            xi = xi + dt * vi
        x_out[i], v_out[i] = xi, vi
    return x_out, v_out


def forces(x: np.ndarray, v: np.ndarray, tau: float, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """``(f_env, f_ope)`` ``[N]`` at the state ``(x, v)``, ``tau`` [s] into the segment."""
    return _forces(x, v, float(tau), *scene)


def substeps(x: np.ndarray, v: np.ndarray, xd: np.ndarray, fd: np.ndarray, w: np.ndarray, press: np.ndarray,
             latch: np.ndarray, tau0: float, dt: float, n: int, gains: Gains,
             scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """``n`` sub-steps of eq. 35 at ``dt`` from ``(x, v)`` with the activations ``w`` ``[N, 3]`` held,
    the first at ``tau0`` [s] into the segment; the new ``(x, v)``.

    ``Λ ẍ = f_ext + w1 Λ (K_p (x_d - x) - K_v ẋ) + w2 (Λ/Λ_d - 1) f_ext - w2 (Λ/Λ_d) C_d ẋ
    + w3 s (f_d - c_f ẋ)``, ``f_ext = f_env + f_ope``, ``s`` = ``press`` (FC's direction: 1 along a
    pressing axis, 0 where FC holds zero force, as the controller's
    :class:`~services.controller.tasks.ContactForceTask`); where ``latch`` is set, a contact over
    ``contact_force`` turns ``s`` to 1 for good (``press`` and ``latch`` are updated in place)."""
    return _substeps(x, v, xd, fd, np.ascontiguousarray(w), press, latch, float(tau0), float(dt), int(n),
                     *gains, *scene)
