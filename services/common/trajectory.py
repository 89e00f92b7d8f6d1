"""Minimum-jerk Cartesian segments and quaternion helpers: the references ``x_d`` that the jobs
publish, and the operator's scripted hand motions."""

from __future__ import annotations

import numpy as np


def min_jerk(s: float) -> float:
    """The minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on [0, 1]: zero velocity and acceleration at
    both ends."""
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def linear(s: float) -> float:
    """A constant speed on [0, 1] (a guarded move: the speed at an unknown contact is the set one)."""
    return min(max(s, 0.0), 1.0)


class Segment:
    """A straight line from ``start`` to ``goal`` at an average ``speed``, along ``profile``
    (:func:`min_jerk`: the peak speed is 1.875 times the average, mid-way)."""

    def __init__(self, start, goal, speed: float, t0: float, min_duration: float = 0.2, profile=min_jerk):
        self.start = np.asarray(start, dtype=float)
        self.goal = np.asarray(goal, dtype=float)
        self.t0 = t0
        self.profile = profile
        self.duration = max(float(np.linalg.norm(self.goal - self.start)) / speed, min_duration)

    def at(self, t: float) -> np.ndarray:
        return self.start + (self.goal - self.start) * self.profile((t - self.t0) / self.duration)

    def done(self, t: float) -> bool:
        return t - self.t0 >= self.duration


class Polyline:
    """Segments one after the other through ``points`` at an average ``speed`` along ``profile``, each
    one value for all legs or one per leg."""

    def __init__(self, points, speed, t0: float, profile=min_jerk):
        legs = len(points) - 1
        speeds = list(speed) if np.ndim(speed) else [speed] * legs
        profiles = list(profile) if isinstance(profile, (list, tuple)) else [profile] * legs
        self.segments = []
        for start, goal, v, shape in zip(points[:-1], points[1:], speeds, profiles, strict=True):
            seg = Segment(start, goal, v, t0, min_duration=1e-3, profile=shape)
            self.segments.append(seg)
            t0 += seg.duration

    def at(self, t: float) -> np.ndarray:
        seg = next((s for s in self.segments if not s.done(t)), self.segments[-1])
        return seg.at(t)

    def done(self, t: float) -> bool:
        return self.segments[-1].done(t)


def quat_multiply(a, b) -> np.ndarray:
    """Hamilton product of two xyzw quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def quat_rotate(q, v) -> np.ndarray:
    """Rotate the vector ``v`` by the xyzw quaternion ``q``."""
    q = np.asarray(q, dtype=float)
    u, w = q[:3], q[3]
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def rotation_quaternion(rotvec) -> np.ndarray:
    """xyzw quaternion of the rotation by the vector ``rotvec`` (3) [rad] (axis-angle)."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    return np.array([*(np.sin(angle / 2) * rotvec / angle), np.cos(angle / 2)])
