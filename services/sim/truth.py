"""Ground truth of the jobs, for evaluation only (``truth/...``; the controller never reads it)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

INSERTED_DEPTH = 1e-3   # [m] beyond any contact tolerance: the tip is below the mouth


def _axis_z(quat) -> np.ndarray:
    return np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]


def peg_truth(tip: np.ndarray, quat, hole, tool_contacts, scene) -> dict:
    """Peg tip relative to the bore axis.

    * ``translation_misalignment_mm``: distance of the peg tip from the bore axis line.
    * ``rotation_misalignment_deg``: angle between the peg axis (out of the tool) and the bore's
      inward axis.
    * ``insertion_depth_m``: depth of the tip below the bore mouth along the axis (< 0 above it).
    * ``in_contact``: the tool touches the hole block; ``contact_force_n``: norm of that force.
    * ``inserted``: the tip is inside the bore (deeper than 1 mm and within the bore radius).
    """
    rel = tip - hole.mouth
    along = float(rel @ hole.axis)
    radial = rel - along * hole.axis
    peg_axis = _axis_z(quat)
    cos = float(np.clip(peg_axis @ (-hole.axis), -1.0, 1.0))
    hole_ids = set(scene.hole_bodies)
    forces = [f for _pos, f, other in tool_contacts if other in hole_ids]
    total = np.sum(forces, axis=0) if forces else np.zeros(3)
    radial_mm = 1000.0 * float(np.linalg.norm(radial))
    return {
        "translation_misalignment_mm": radial_mm,
        "rotation_misalignment_deg": math.degrees(math.acos(cos)),
        "insertion_depth_m": -along,
        "in_contact": bool(forces),
        "contact_force_n": float(np.linalg.norm(total)),
        "inserted": bool(-along > INSERTED_DEPTH and radial_mm < 500.0 * hole.diameter),
        "hole_mouth": hole.mouth.copy(),
        "hole_axis": hole.axis.copy(),
            }


def plate_truth(tip: np.ndarray, scene, tool_contacts) -> dict:
    """Tool against the plate: contact, normal force, and the tip's position on the plate."""
    forces = [f for _pos, f, other in tool_contacts if other == scene.plate]
    total = np.sum(forces, axis=0) if forces else np.zeros(3)
    pos = scene.plate_center
    return {
        "plate_contact": bool(forces),
        "plate_force_n": float(total[2]),
        "tip_on_plate_xy": (float(tip[0] - pos[0]), float(tip[1] - pos[1])),
        "tip_height_above_plate_m": float(tip[2] - scene.plate_top),
    }
