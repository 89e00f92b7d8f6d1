"""The peg's accommodation in the bore: the job's target yields to the sensed side wrench.

In the bore the peg must follow the bore's axis, which the job does not know (the hole is clamped
off and tilted from where the job believes it). IK holds the tool on the believed axis, so every
millimetre and degree of the difference comes back as a side force and a tilting moment on the
bore's walls, and with FC pressing along the axis the peg wedges (two-point contact). Like a
remote-centre compliance, the job moves its target along the sensed force and turns it about the
sensed moment, both perpendicular to the bore's axis, at a rate proportional to them (an integral
admittance: ``ṗ = k_f f_side``, ``θ̇ = k_m m_side``), so the wrench that IK adds decays and the peg
aligns with the bore. The components along the axis are FC's. The accumulated shift and tilt are
bounded; :meth:`reset` forgets them (each insertion starts from the taught pose).
"""

from __future__ import annotations

import numpy as np

from services.common.trajectory import rotation_quaternion


class Accommodation:
    def __init__(self, cfg, axis):
        """``cfg``: the peg job's configuration (``align_gain``, ``align_gain_rot``, ``align_max_shift``,
        ``align_max_tilt_deg``); ``axis``: unit vector out of the bore (W)."""
        self.k_f, self.k_m = float(cfg.align_gain), float(cfg.align_gain_rot)
        self.max_shift, self.max_tilt = float(cfg.align_max_shift), float(np.radians(cfg.align_max_tilt_deg))
        self.axis = np.asarray(axis, dtype=float)
        self.shift = np.zeros(3)  # added to the target position [m], W
        self.tilt = np.zeros(3)   # rotation vector applied to the target orientation [rad], W
        self._t = None

    def reset(self) -> None:
        self.shift[:] = 0.0
        self.tilt[:] = 0.0
        self._t = None

    def _side(self, v) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return v - (v @ self.axis) * self.axis

    def update(self, t: float, f_env_world) -> None:
        """One tick with the sensed environment wrench on the tool ``[f; m]`` (W axes, at the tcp)."""
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        self.shift = _bounded(self.shift + self.k_f * dt * self._side(f_env_world[:3]), self.max_shift)
        self.tilt = _bounded(self.tilt + self.k_m * dt * self._side(f_env_world[3:6]), self.max_tilt)

    def hold(self) -> None:
        """Not accommodating this tick: keep shift and tilt, and start the next rate interval afresh."""
        self._t = None

    def quaternion(self) -> np.ndarray:
        """The tilt as an xyzw quaternion (W), to multiply onto the target orientation from the left."""
        return rotation_quaternion(self.tilt)


def _bounded(v: np.ndarray, limit: float) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    return v if norm <= limit else v * (limit / norm)
