"""The sensing of the real setup, computed from the simulator's own forces.

* ``contact forces`` come from ``getContactPoints`` (normal + two friction directions, the impulses
  of the last step divided by dt), as forces acting ON the robot/tool body, at the contact point.
* ``tau_ext`` (joint torque sensing): for every robot link that is touched (the tool body counts as
  the ``tool`` link it is welded to) and for the operator's wrench on ``panda_link7``, the net force
  F and moment M about the link's centre of mass are mapped with that point's Jacobian:
  ``tau_ext = sum_links Jv^T F + Jw^T M``.  Sign: the torque the environment exerts on the joints,
  so ``f_ext = J^{T+} tau_ext`` is the wrench exerted on the robot.
* ``F/T``: the net contact wrench on the tool body, about the sensor's tool-side face (origin of the
  ``tool`` link frame), in that frame: what the tool touches and nothing else, so the tool's weight
  and inertia are compensated exactly (a real sensor needs that model; the sim has no bias).
"""

from __future__ import annotations

import numpy as np
import pybullet as p


def contact_forces(cid: int, body: int) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """Contacts of ``body`` with anything: (link of body, other body, point on body, force on body)."""
    out = []
    for c in p.getContactPoints(bodyA=body, physicsClientId=cid):
        # c: flag, bodyA, bodyB, linkA, linkB, posA, posB, normalOnB, dist, fN, f1, dir1, f2, dir2
        if c[1] == body:
            link, other, pos, sign = c[3], c[2], c[5], 1.0
        else:  # reported the other way round: body is B, the force on B is the opposite
            link, other, pos, sign = c[4], c[1], c[6], -1.0
        force = (c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13]))
        out.append((link, other, np.asarray(pos), sign * force))
    return out


def wrench_about(points_forces, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Net force and moment about ``origin`` of (point, force) pairs (world frame)."""
    force = np.zeros(3)
    moment = np.zeros(3)
    for pos, f in points_forces:
        force += f
        moment += np.cross(pos - origin, f)
    return force, moment


def link_com(cid: int, robot: int, link: int) -> np.ndarray:
    return np.asarray(p.getLinkState(robot, link, physicsClientId=cid)[0])


def jacobian(cid: int, robot: int, link: int, q: list[float], local=(0.0, 0.0, 0.0)) -> np.ndarray:
    """6x7 Jacobian [Jv; Jw] (world frame) of a point given in ``link``'s centre-of-mass frame."""
    zeros = [0.0] * len(q)
    jv, jw = p.calculateJacobian(robot, link, list(local), q, zeros, zeros, physicsClientId=cid)
    return np.vstack((np.asarray(jv), np.asarray(jw)))


def joint_torques_from_wrenches(cid: int, robot: int, q: list[float],
                                per_link: dict[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """sum over links of J(link com)^T [F; M], M taken about that link's centre of mass."""
    tau = np.zeros(len(q))
    for link, (force, moment) in per_link.items():
        if link < 0:
            continue  # the fixed base: no joint feels it
        tau += jacobian(cid, robot, link, q).T @ np.concatenate((force, moment))
    return tau
