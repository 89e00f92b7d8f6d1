"""Helpers of the simulator tests (a module of its own: ``conftest`` names clash across folders)."""

from __future__ import annotations

import numpy as np

from services.sim.drive import TipImpedance


def drive_down(world, target_xy, depth_below_mouth, steps=2200, ramp=1400, ff=(0.0, 0.0, 0.0),
               k_posture=1.0):
    """Tip impedance from the reset pose to (target_xy, mouth z - depth), ramped; returns the driver."""
    drv = TipImpedance(world, k_posture=k_posture)
    x0, quat0 = world.tcp_pose()
    z_end = world.hole_pose()[0][2] - depth_below_mouth
    for k in range(steps):
        s = min(1.0, k / ramp)
        xd = np.array([x0[0] + s * (target_xy[0] - x0[0]), x0[1] + s * (target_xy[1] - x0[1]),
                       x0[2] + s * (z_end - x0[2])])
        world.step(drv.torque(xd, quat0, ff))
    return drv
