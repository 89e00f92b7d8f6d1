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

Cost: ``sense`` makes one ``getLinkState`` and one ``calculateJacobian`` per touched link (none for a
link that its points push with no force: about half the points in the bore are such) and does its
arithmetic on PyBullet's own tuples with plain floats: with the handful of points a contact has, that
is cheaper than building arrays.  The sums run in a fixed order, so a run repeats bit for bit; they
agree with numpy's matrix products (whose BLAS may fuse multiply-adds) to a few units in the last place.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

OPERATOR_LINK = 6      # panda_link7, above the F/T sensor
OPERATOR_POINT = np.array([0.0, 0.0, 0.08])   # in panda_link7's frame: its centre of mass

# a contact point c from getContactPoints(bodyA=body):
# c: flag, bodyA, bodyB, linkA, linkB, posA, posB, normalOnB, dist, fN, f1, dir1, f2, dir2
# PyBullet's ``contactNormalOnB`` points from B to A, so the normal force on A is ``fN * n``; the
# friction forces ``f1 * dir1 + f2 * dir2`` are likewise on A (checked by a sliding test).  A point
# reported the other way round (body as B) has its link, its point and the opposite force.


def sense(cid: int, robot: int, cps, q: list[float], tool_link: int, op=None):
    """(F/T reading (6), tau_ext (7)) of the contact points ``cps`` of ``robot`` and of the operator's
    wrench ``op`` (6, W, at panda_link7's centre of mass; None: no hand), at joint positions ``q``.
    Either is None where nothing acts on it (the tool touches nothing; no joint feels anything)."""
    wrenches = link_wrenches(cid, robot, cps)
    if op is not None and OPERATOR_LINK not in wrenches:
        wrenches[OPERATOR_LINK] = (frame(cid, robot, OPERATOR_LINK)[1], (0.0,) * 6)
    ft = tau = None
    for link, (rot9, w) in wrenches.items():
        if link == tool_link:               # the F/T sees the tool's contacts only
            ft = in_frame(w, rot9)
        if link == OPERATOR_LINK and op is not None:   # the operator's hand: at link 7's COM
            arm = np.asarray(rot9).reshape(3, 3) @ OPERATOR_POINT
            f = np.array(w[:3]) + op[:3]
            m = np.array(w[3:]) + op[3:] + np.cross(arm, op[:3])
            w = f.tolist() + m.tolist()
        elif not any(w):
            continue                        # touching without force: no joint feels it
        t = joint_torque(cid, robot, link, q, w)
        tau = t if tau is None else [a + b for a, b in zip(tau, t, strict=True)]
    return ft, tau


def link_wrenches(cid: int, robot: int, cps) -> dict[int, tuple]:
    """link -> (its frame's rotation (9, row-major), the contact wrench (6, W) about its frame's origin)
    for every touched link of ``robot``, in ascending order; the fixed base (no joint feels it) left out."""
    if not cps:
        return {}
    first = link_of(cps[0], robot)
    if first >= 0:                          # the usual case: one link (the tool) touches
        origin, rot9 = frame(cid, robot, first)
        w = wrench_about(cps, robot, first, origin)
        if w is not None:
            return {first: (rot9, w)}
    out = {}
    for link, points in by_link(cps, robot).items():
        if link >= 0:
            origin, rot9 = frame(cid, robot, link)
            out[link] = (rot9, wrench_about(points, robot, link, origin))
    return out


def link_of(c, body: int) -> int:
    """The link of ``body`` that contact point ``c`` touches."""
    return c[3] if c[1] == body else c[4]


def by_link(cps, body: int) -> dict[int, tuple]:
    """The contact points of ``body`` grouped by its link, links in ascending order."""
    links = [link_of(c, body) for c in cps]
    return {link: tuple(c for c, k in zip(cps, links, strict=True) if k == link)
            for link in sorted(set(links))}


def point_force(c, body: int) -> tuple[tuple, tuple, int]:
    """(point on ``body``, force on ``body``, the other body) of one contact point (W)."""
    if c[1] == body:
        pos, fn, f1, f2, other = c[5], c[9], c[10], c[12], c[2]
    else:
        pos, fn, f1, f2, other = c[6], -c[9], -c[10], -c[12], c[1]
    (nx, ny, nz), (ax, ay, az), (bx, by, bz) = c[7], c[11], c[13]
    return pos, (fn * nx + f1 * ax + f2 * bx, fn * ny + f1 * ay + f2 * by, fn * nz + f1 * az + f2 * bz), other


def wrench_about(cps, body: int, link: int, origin) -> tuple[float, ...] | None:
    """(Fx, Fy, Fz, Mx, My, Mz): net force on ``body`` of the contact points ``cps``, all on ``link``,
    and its moment sum(r x f) about ``origin`` (W); None when a point is on another link."""
    ox, oy, oz = origin
    fx = fy = fz = mx = my = mz = 0.0
    for _, a, _, link_a, link_b, pos_a, pos_b, (nx, ny, nz), _, fn, f1, (ax, ay, az), f2, (bx, by, bz) in cps:
        if a == body:
            if link_a != link:
                return None
            px, py, pz = pos_a
        else:
            if link_b != link:
                return None
            (px, py, pz), fn, f1, f2 = pos_b, -fn, -f1, -f2
        if fn == 0.0 and f1 == 0.0 and f2 == 0.0:
            continue                        # a point within reach that pushes nothing (about half)
        gx = fn * nx + f1 * ax + f2 * bx
        gy = fn * ny + f1 * ay + f2 * by
        gz = fn * nz + f1 * az + f2 * bz
        rx, ry, rz = px - ox, py - oy, pz - oz
        fx += gx
        fy += gy
        fz += gz
        mx += ry * gz - rz * gy
        my += rz * gx - rx * gz
        mz += rx * gy - ry * gx
    return fx, fy, fz, mx, my, mz


def in_frame(w, rot9) -> tuple[float, ...]:
    """A wrench (6, W) in the frame of the row-major rotation ``rot9`` (9, frame to W): R^T f, R^T m."""
    fx, fy, fz, mx, my, mz = w
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rot9
    return (fx * r0 + fy * r3 + fz * r6, fx * r1 + fy * r4 + fz * r7, fx * r2 + fy * r5 + fz * r8,
            mx * r0 + my * r3 + mz * r6, mx * r1 + my * r4 + mz * r7, mx * r2 + my * r5 + mz * r8)


def joint_torque(cid: int, robot: int, link: int, q: list[float], w) -> list[float]:
    """J(link frame origin)^T w, w = (F, M about that origin) (W)."""
    zeros = [0.0] * len(q)
    jv, jw = p.calculateJacobian(robot, link, [0.0, 0.0, 0.0], q, zeros, zeros, physicsClientId=cid)
    fx, fy, fz, mx, my, mz = w
    return [fx * a + fy * b + fz * c + mx * d + my * e + mz * g
            for a, b, c, d, e, g in zip(*jv, *jw, strict=True)]


def frame(cid: int, robot: int, link: int) -> tuple[tuple, tuple]:
    """World position (3) and row-major rotation (9) of ``link``'s URDF frame, as PyBullet's tuples."""
    s = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=cid)
    return s[4], p.getMatrixFromQuaternion(s[5])


def link_frame(cid: int, robot: int, link: int) -> tuple[np.ndarray, np.ndarray]:
    """World position and 3x3 rotation of ``link``'s URDF frame (not its centre of mass)."""
    origin, rot9 = frame(cid, robot, link)
    return np.asarray(origin), np.asarray(rot9).reshape(3, 3)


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
