"""The FR3 as the controller models it and as franka-sim simulates it.

The repository's FR3 (``services/common/robots/fr3``: franka_description's URDF, Menagerie's MJCF,
mesh-free) carries the arm; the F/T sensor and the tool are added to both from the ``robot``
section, as on the simulated Panda, so that the controller's Pinocchio model and franka-sim's
MuJoCo model are the same robot:

- :func:`franka_config` gives the configuration the controller runs with on a real arm: the
  ``robot`` section with the FR3's URDF, flange and limits (``franka`` section) in place of the
  Panda's.
- :func:`tool_load` is the sensor and tool as one rigid load on the flange (``set_load``).
- :func:`sim_mjcf_path` writes franka-sim's model: the arm's MJCF with that load as a body on the
  flange.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from services.common.config import Config
from services.common.robot_description import cylinder_inertia, tool_geometry

FR3_DIR = Path(__file__).resolve().with_name("fr3")
FR3_URDF = FR3_DIR / "fr3.urdf"
FR3_MJCF = FR3_DIR / "fr3.xml"
FR3_FLANGE = "link8"            # franka_description: link7 + 0.107 m along its z, no rotation
FR3_LINK7 = "link7"             # libfranka's O_T_EE in franka-sim (its F_T_EE is the identity)
FLANGE_OFFSET_Z = 0.107         # [m] link7 -> flange
MJCF_LINK7 = "fr3_link7"
MJCF_LOAD_BODY = "a3cqp_tool"


def fr3_robot_config(robot_cfg, franka_cfg):
    """The ``robot`` section for the FR3: its URDF, flange, limits and rotor inertia."""
    return dataclasses.replace(
        robot_cfg, kind="franka", urdf=str(FR3_URDF), flange_link=FR3_FLANGE,
        dq_max=franka_cfg.dq_max, ddq_max=franka_cfg.ddq_max, tau_max=franka_cfg.tau_max,
        armature=franka_cfg.armature)


def franka_config(cfg) -> Config:
    """``cfg`` with its ``robot`` section replaced by the FR3's (:func:`fr3_robot_config`)."""
    robot = fr3_robot_config(cfg.robot, cfg.franka)
    return Config(sections={**cfg.sections, "robot": robot}, source=cfg.source)


def tool_load(robot_cfg) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass [kg], centre of mass in the flange frame [m] (3), inertia about it [kg m^2] (3x3)) of the
    F/T sensor and the tool together, the solid cylinders of the robot description."""
    diameter, length, mass_tool = tool_geometry(robot_cfg)
    ls, ms = robot_cfg.sensor_length, robot_cfg.sensor_mass
    parts = [(ms, 0.0225, ls, ls / 2), (mass_tool, diameter / 2, length, ls + length / 2)]
    mass = sum(m for m, *_ in parts)
    if mass <= 0.0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com_z = sum(m * z for m, _, _, z in parts) / mass
    inertia = np.zeros((3, 3))
    for m, radius, height, z in parts:
        ixx, izz = cylinder_inertia(m, max(radius, 1e-3), max(height, 1e-3))
        shift = m * (z - com_z) ** 2  # parallel axes, along the flange's z
        inertia += np.diag([ixx + shift, ixx + shift, izz])
    return mass, np.array([0.0, 0.0, com_z]), inertia


def sim_mjcf_text(robot_cfg) -> str:
    """The FR3 MJCF with the sensor and the tool as one body on the flange (for franka-sim)."""
    root = ET.fromstring(FR3_MJCF.read_text())
    link7 = next(b for b in root.iter("body") if b.get("name") == MJCF_LINK7)
    mass, com, inertia = tool_load(robot_cfg)
    if mass > 0.0:
        body = ET.SubElement(link7, "body", name=MJCF_LOAD_BODY, pos=f"0 0 {FLANGE_OFFSET_Z}")
        full = (inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])
        ET.SubElement(body, "inertial", pos=" ".join(f"{v:.9g}" for v in com), mass=f"{mass:.9g}",
                      fullinertia=" ".join(f"{v:.9g}" for v in full))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def sim_mjcf_path(robot_cfg, directory: str | Path | None = None) -> Path:
    """Write :func:`sim_mjcf_text` once per content; its path (franka-sim's ``$FR3_MJCF``)."""
    text = sim_mjcf_text(robot_cfg)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    directory = Path(directory or Path(tempfile.gettempdir()) / "a3cqp-urdf")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"fr3_{robot_cfg.tool}_{digest}.xml"
    if not path.exists():
        path.write_text(text)
    return path
