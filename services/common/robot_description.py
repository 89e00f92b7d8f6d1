"""The one robot description that the simulator, the controller and the dashboard all load.

It is the arm of ``robot.urdf`` (the Panda of ``pybullet_data``, or the FR3 of
``services/common/robots/fr3`` on a real arm) with the gripper taken off and, on the flange
(``robot.flange_link``), the paper's
setup: a 6-axis F/T sensor (``ft_sensor``), the tool bolted to it (``tool``: a peg or a polishing
disc) and a massless tool-centre-point link ``tcp`` at the tool tip.  Generating it from the
config keeps the simulator's physics and the controller's Pinocchio model the same robot.

Chain (all fixed joints after ``panda_joint7``)::

    panda_link7 -panda_joint8-> panda_link8 -ft_sensor_joint-> ft_sensor
                -tool_joint-> tool -tcp_joint-> tcp

``tool_joint`` is the joint whose reaction is the F/T measurement (tool side).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import pybullet_data

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
REMOVED_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_grasptarget")
REMOVED_JOINTS = ("panda_hand_joint", "panda_finger_joint1", "panda_finger_joint2",
                  "panda_grasptarget_hand")
SENSOR_JOINT = "tool_joint"
TCP_LINK = "tcp"
TOOL_LINK = "tool"


def tool_geometry(robot_cfg) -> tuple[float, float, float]:
    """(diameter, length, mass) of the configured tool."""
    if robot_cfg.tool == "peg":
        return robot_cfg.peg_diameter, robot_cfg.peg_length, robot_cfg.peg_mass
    return robot_cfg.disc_diameter, robot_cfg.disc_length, robot_cfg.disc_mass


def cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float]:
    ixx = mass * (3 * radius**2 + length**2) / 12.0
    izz = mass * radius**2 / 2.0
    return ixx, izz


def _add_link(robot: ET.Element, name: str, mass: float, radius: float, length: float,
              com_z: float, rgba: str | None) -> None:
    link = ET.SubElement(robot, "link", name=name)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=f"0 0 {com_z}", rpy="0 0 0")
    mass = max(mass, 1e-4)
    ixx, izz = cylinder_inertia(mass, max(radius, 1e-3), max(length, 1e-3))
    ET.SubElement(inertial, "mass", value=f"{mass}")
    ET.SubElement(inertial, "inertia", ixx=f"{ixx}", iyy=f"{ixx}", izz=f"{izz}",
                  ixy="0", ixz="0", iyz="0")
    if rgba is not None and length > 0:
        visual = ET.SubElement(link, "visual")
        ET.SubElement(visual, "origin", xyz=f"0 0 {com_z}", rpy="0 0 0")
        geometry = ET.SubElement(visual, "geometry")
        ET.SubElement(geometry, "cylinder", radius=f"{radius}", length=f"{length}")
        material = ET.SubElement(visual, "material", name=f"{name}_material")
        ET.SubElement(material, "color", rgba=rgba)


def _add_fixed_joint(robot: ET.Element, name: str, parent: str, child: str, z: float) -> None:
    joint = ET.SubElement(robot, "joint", name=name, type="fixed")
    ET.SubElement(joint, "parent", link=parent)
    ET.SubElement(joint, "child", link=child)
    ET.SubElement(joint, "origin", xyz=f"0 0 {z}", rpy="0 0 0")


def build_urdf_text(robot_cfg) -> str:
    """The URDF text of the Panda with F/T sensor and tool, mesh paths made absolute."""
    source = Path(robot_cfg.urdf)
    if not source.is_absolute():
        source = Path(pybullet_data.getDataPath()) / source
    tree = ET.parse(source)
    robot = tree.getroot()
    for element in list(robot):
        if element.tag == "link" and element.get("name") in REMOVED_LINKS:
            robot.remove(element)
        elif element.tag == "joint" and element.get("name") in REMOVED_JOINTS:
            robot.remove(element)
    for mesh in robot.iter("mesh"):
        filename = mesh.get("filename", "")
        if filename.startswith("package://"):
            filename = filename[len("package://"):]
        if not os.path.isabs(filename):
            mesh.set("filename", str((source.parent / filename).resolve()))
    diameter, length, mass = tool_geometry(robot_cfg)
    sensor_length = robot_cfg.sensor_length
    _add_link(robot, "ft_sensor", robot_cfg.sensor_mass, 0.0225, sensor_length,
              sensor_length / 2, "0.3 0.3 0.3 1")
    _add_fixed_joint(robot, "ft_sensor_joint", robot_cfg.flange_link, "ft_sensor", 0.0)
    _add_link(robot, TOOL_LINK, mass, diameter / 2, length, length / 2, "0.75 0.75 0.8 1")
    _add_fixed_joint(robot, SENSOR_JOINT, "ft_sensor", TOOL_LINK, sensor_length)
    _add_link(robot, TCP_LINK, 0.0, 0.0, 0.0, 0.0, None)
    _add_fixed_joint(robot, "tcp_joint", TOOL_LINK, TCP_LINK, length)
    ET.indent(tree)
    return ET.tostring(robot, encoding="unicode")


def urdf_path(robot_cfg, directory: str | os.PathLike | None = None) -> str:
    """Write the generated URDF (once per content) and return its path."""
    text = build_urdf_text(robot_cfg)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    directory = Path(directory or Path(tempfile.gettempdir()) / "a3cqp-urdf")
    directory.mkdir(parents=True, exist_ok=True)
    arm = ET.fromstring(text).get("name", "robot")
    path = directory / f"{arm}_{robot_cfg.tool}_{digest}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return str(path)
