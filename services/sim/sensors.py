"""The sensing of the real setup, computed from the simulator's own forces.

* ``contact forces`` come from ``getContactPoints`` (normal + two friction directions, the impulses
  of the last step divided by dt), as forces acting ON the robot/tool body, at the contact point.
* ``tau_ext`` (joint torque sensing): for every robot link that is touched (the tool body counts as
  the ``tool`` link it is welded to) and for the operator's wrench on ``panda_link7``, the net force
  F and moment M about the link's frame origin are mapped with that point's Jacobian:
  ``tau_ext = sum_links Jv^T F + Jw^T M``.  Sign: the torque the environment exerts on the joints,
  so ``f_ext = J^{T+} tau_ext`` is the wrench exerted on the robot.
* ``F/T``: the net contact wrench on the tool body, about the sensor's tool-side face (origin of the
  ``tool`` link frame), in that frame: what the tool touches and nothing else, so the tool's weight
  and inertia are compensated exactly (a real sensor needs that model; the sim has no bias).
"""

from __future__ import annotations

import numpy as np
import pybullet as p


def contact_forces(cid: int, body: int):
    """Contacts of ``body``: its links (n,), the other bodies (n,), points on it (n,3), forces on it (n,3).

    One ``getContactPoints`` query, parsed into one array (one tuple per point, no per-point numpy work).
    PyBullet's ``contactNormalOnB`` points from B to A, so the normal force on A is ``fN * n``;
    the friction forces ``f1 * dir1 + f2 * dir2`` are likewise on A (checked by a sliding test).
    """
    cps = p.getContactPoints(bodyA=body, physicsClientId=cid)
    if not cps:
        return _EMPTY
    # c: flag, bodyA, bodyB, linkA, linkB, posA, posB, normalOnB, dist, fN, f1, dir1, f2, dir2
    # a point reported the other way round (body as B): its link, its point, and the opposite force
    rows = np.array([(c[3], c[2], *c[5], c[9], c[10], c[12], *c[7], *c[11], *c[13]) if c[1] == body else
                     (c[4], c[1], *c[6], -c[9], -c[10], -c[12], *c[7], *c[11], *c[13]) for c in cps])
    forces = np.matmul(rows[:, None, 5:8], rows[:, 8:17].reshape(-1, 3, 3))[:, 0]
    return rows[:, 0].astype(int), rows[:, 1].astype(int), rows[:, 2:5], forces


_EMPTY = (np.zeros(0, dtype=int), np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 3)))


def wrench_about(pos: np.ndarray, forces: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Net force and moment about ``origin`` of forces (n,3) at points (n,3) (world frame).

    The moment sum(r x f) is the antisymmetric part of C = sum(r f^T): one matrix product for all points.
    """
    if len(forces) == 0:
        return np.zeros(3), np.zeros(3)
    c = ((pos - origin).T @ forces).tolist()
    return forces.sum(axis=0), np.array((c[1][2] - c[2][1], c[2][0] - c[0][2], c[0][1] - c[1][0]))


def link_frame(cid: int, robot: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    """World position and 3x3 rotation of ``link``'s URDF frame (not its centre of mass)."""
    s = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=cid)
    return np.asarray(s[4]), np.asarray(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)


def jacobian(cid: int, robot: int, link: int, q: list[float], local=(0.0, 0.0, 0.0)) -> np.ndarray:
    """6x7 Jacobian [Jv; Jw] (world frame) of a point given in ``link``'s URDF frame.

    Measured with pybullet 3.2.7: ``calculateJacobian``'s ``localPosition`` is taken in the link's URDF
    frame, not (as its documentation says) about the centre of mass: cancelling a force applied at the
    COM of panda_link7 holds the arm still only with local = the COM offset (0, 0, 0.08).
    """
    zeros = [0.0] * len(q)
    jv, jw = p.calculateJacobian(robot, link, list(local), q, zeros, zeros, physicsClientId=cid)
    return np.array(jv + jw)


def point_jacobian(cid: int, robot: int, link: int, q: list[float], point_world) -> np.ndarray:
    """Jacobian of the point of ``link`` now at ``point_world``."""
    origin, rot = link_frame(cid, robot, link)
    return jacobian(cid, robot, link, q, rot.T @ (np.asarray(point_world) - origin))


def joint_torques_from_wrenches(cid: int, robot: int, q: list[float],
                                per_link: dict[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """sum over links of J(link frame origin)^T [F; M], M taken about that link's frame origin."""
    tau = np.zeros(len(q))
    for link, (force, moment) in per_link.items():
        if link < 0:
            continue  # the fixed base: no joint feels it
        tau += np.concatenate((force, moment)) @ jacobian(cid, robot, link, q)
    return tau
