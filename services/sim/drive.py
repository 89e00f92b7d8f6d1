"""A simple Cartesian impedance on the tool tip, from PyBullet's own model.

Not the project's controller: it exists to drive the simulator in tests and benchmarks
(gravity compensation + J^T (K e - D v) + joint damping, and a joint spring towards ``q_ready``
projected into the nullspace of J^T, so that at rest the tip force is exactly K e + f_ff).
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from services.sim import sensors


def rotation_error(quat_d, quat) -> np.ndarray:
    """Rotation vector (W) taking ``quat`` to ``quat_d``."""
    _, q_err = p.multiplyTransforms((0, 0, 0), quat_d, (0, 0, 0), p.invertTransform((0, 0, 0), quat)[1])
    axis, angle = p.getAxisAngleFromQuaternion(q_err)
    if angle > np.pi:
        angle -= 2 * np.pi
    return np.asarray(axis) * angle


class TipImpedance:
    """tau = g + J^T [K_t (x_d - x) - D_t v + f_ff; K_r e_r - D_r w] + N (k_q (q_r - q) - d dq).

    N = I - J^T (J^T)^+ : posture and joint damping exert no force at the tip.
    """

    def __init__(self, world, k_trans=2000.0, k_rot=60.0, zeta=1.0, joint_damping=0.5, k_posture=5.0):
        self.world = world
        self.k_t, self.k_r = k_trans, k_rot
        self.d_t = 2 * zeta * np.sqrt(k_trans * 2.0)   # ~2 kg apparent mass at the tip
        self.d_r = 2 * zeta * np.sqrt(k_rot * 0.02)
        self.d_q = joint_damping
        self.k_q = k_posture
        self.q_ready = np.asarray(world.q_ready)

    def torque(self, x_d, quat_d, f_ff=(0.0, 0.0, 0.0)) -> np.ndarray:
        w = self.world
        q, dq, _ = w.joint_state()
        ql = q.tolist()
        jac = sensors.jacobian(w.cid, w.robot, w.tcp_link, ql)
        x, quat = w.tcp_pose()
        v = jac @ dq
        f = self.k_t * (np.asarray(x_d) - x) - self.d_t * v[:3] + np.asarray(f_ff)
        m = self.k_r * rotation_error(quat_d, quat) - self.d_r * v[3:]
        null = np.eye(len(q)) - jac.T @ np.linalg.pinv(jac.T)
        posture = null @ (self.k_q * (self.q_ready - q) - self.d_q * dq)
        return w.gravity_torque(q) + jac.T @ np.concatenate((f, m)) + posture
