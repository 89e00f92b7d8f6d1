"""The FR3 as the dashboard draws it: the repository's URDF (kinematics, the F/T sensor and the tool of
the ``robot`` section; no meshes) with visual geometry added to the arm's links ``link0``..``link7``.

- With the ``franky-sim`` package installed (its wheel ships ``franky_sim/assets/fr3.urdf`` and the
  83 MB of meshes beside it), each link gets the ``<visual>`` elements of franky-sim's link of the
  same name (franky-sim prefixes its names: ``fr3_link3`` is our ``link3``), mesh paths made
  absolute.  The package is found with :func:`importlib.util.find_spec`, never imported (it pulls
  MuJoCo).
- Without it (and for a link it has no visual for), each link is drawn as primitives: a dark
  cylinder about its joint axis and a light one along the segment to its child joint, so the arm
  is visible and moves; the log says once that the meshes come from franky-sim when it is
  installed.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import logging
import os
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from services.common.robot_description import build_urdf_text

log = logging.getLogger("a3cqp.dashboard")

FR3_LINKS = tuple(f"link{i}" for i in range(8))   # the arm's links that get a visual
FLANGE = "link8"
FRANKY_PREFIXES = ("", "fr3_")                     # franky-sim's fr3.urdf names them fr3_link0..
JOINT_RADIUS, SEGMENT_RADIUS = 0.055, 0.042        # [m] the primitives (the FR3's links are ~0.11 m wide)
JOINT_RGBA, SEGMENT_RGBA = "0.25 0.26 0.29 1", "0.92 0.92 0.94 1"

_said_no_meshes = False


def franky_sim_assets() -> Path | None:
    """``franky_sim/assets`` of an installed franky-sim (its ``fr3.urdf`` there), else None."""
    try:
        spec = importlib.util.find_spec("franky_sim")
    except (ImportError, ValueError):
        return None
    if spec is None:
        return None
    for location in spec.submodule_search_locations or ():
        assets = Path(location) / "assets"
        if (assets / "fr3.urdf").is_file():
            return assets
    return None


def _mesh_path(filename: str, base: Path) -> str:
    """An absolute path for a franky-sim mesh: relative to its URDF, or ``package://PKG/rest``
    (tried as ``base/PKG/rest``, then ``base/rest``)."""
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        candidates = [base / rest]
        if "/" in rest:
            candidates.append(base / rest.split("/", 1)[1])
        for candidate in candidates:
            if candidate.exists():
                return str(candidate.resolve())
        return str(candidates[-1].resolve())
    if os.path.isabs(filename):
        return filename
    return str((base / filename).resolve())


def franky_visuals(assets: Path) -> dict[str, list[ET.Element]]:
    """Our link name -> copies of the ``<visual>`` elements of franky-sim's link of that name (absolute
    mesh paths; a material the visual names is filled in from the robot's top-level one)."""
    source = assets / "fr3.urdf"
    root = ET.parse(source).getroot()
    materials = {m.get("name"): m for m in root.findall("material")}
    links = {link.get("name"): link for link in root.findall("link")}
    out: dict[str, list[ET.Element]] = {}
    for name in FR3_LINKS:
        link = next((links[p + name] for p in FRANKY_PREFIXES if p + name in links), None)
        if link is None:
            continue
        visuals = []
        for visual in link.findall("visual"):
            visual = copy.deepcopy(visual)
            for mesh in visual.iter("mesh"):
                mesh.set("filename", _mesh_path(mesh.get("filename", ""), source.parent))
            for material in visual.findall("material"):
                named = materials.get(material.get("name"))
                if len(material) == 0 and named is not None:
                    material.extend(copy.deepcopy(list(named)))
            visuals.append(visual)
        if visuals:
            out[name] = visuals
    return out


def _rpy_aligning_z(v: np.ndarray) -> str:
    """URDF ``rpy`` of a rotation taking +z onto the unit vector ``v``."""
    x, y, z = v
    pitch = float(np.arctan2(np.hypot(x, y), z))
    yaw = float(np.arctan2(y, x)) if np.hypot(x, y) > 1e-9 else 0.0
    return f"0 {pitch:.9g} {yaw:.9g}"  # R = Rz(yaw) Ry(pitch): z -> (cos yaw sin p, sin yaw sin p, cos p)


def _cylinder(name: str, radius: float, length: float, xyz, rpy: str, rgba: str) -> ET.Element:
    visual = ET.Element("visual", name=name)
    ET.SubElement(visual, "origin", xyz=" ".join(f"{c:.9g}" for c in xyz), rpy=rpy)
    geometry = ET.SubElement(visual, "geometry")
    ET.SubElement(geometry, "cylinder", radius=f"{radius}", length=f"{length:.9g}")
    material = ET.SubElement(visual, "material", name=f"{name}_material")
    ET.SubElement(material, "color", rgba=rgba)
    return visual


def primitive_visuals(robot: ET.Element) -> dict[str, list[ET.Element]]:
    """Our link name -> primitives: a cylinder about its joint axis (z, link1..link7) and one along
    the segment from its origin to its child joint (where that segment is not zero)."""
    chain = set(FR3_LINKS) | {FLANGE}
    child_joint = {}
    for joint in robot.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is not None and child is not None and child.get("link") in chain:
            child_joint[parent.get("link")] = joint
    out: dict[str, list[ET.Element]] = {}
    for name in FR3_LINKS:
        visuals = []
        if name != "link0":  # link0 is the base: no joint of its own
            visuals.append(_cylinder(f"{name}_joint", JOINT_RADIUS, 2 * JOINT_RADIUS, (0, 0, 0),
                                     "0 0 0", JOINT_RGBA))
        joint = child_joint.get(name)
        origin = joint.find("origin") if joint is not None else None
        v = np.array([float(c) for c in (origin.get("xyz", "0 0 0") if origin is not None
                                          else "0 0 0").split()])
        length = float(np.linalg.norm(v))
        if length > 1e-6:
            visuals.append(_cylinder(f"{name}_segment", SEGMENT_RADIUS, length, v / 2,
                                     _rpy_aligning_z(v / length), SEGMENT_RGBA))
        out[name] = visuals
    return out


def display_urdf_text(robot_cfg, assets: Path | None | str = "find") -> tuple[str, str]:
    """(URDF text, what its arm is drawn with: ``"franky-sim meshes"`` or ``"primitives"``) of the
    FR3 of ``robot_cfg`` (:func:`~services.common.robot_description.build_urdf_text`: arm, sensor,
    tool, tcp) with visuals on link0..link7.  ``assets``: franky-sim's assets folder, None for
    none, ``"find"`` (default): :func:`franky_sim_assets`."""
    global _said_no_meshes
    robot = ET.fromstring(build_urdf_text(robot_cfg))
    if assets == "find":
        assets = franky_sim_assets()
    visuals, kind = {}, "primitives"
    if assets is not None:
        try:
            visuals = franky_visuals(Path(assets))
        except (OSError, ET.ParseError) as exc:
            log.warning("dashboard: franky-sim's fr3.urdf in %s did not load (%s): the FR3 is drawn "
                        "with primitives", assets, exc)
        else:
            if visuals:
                kind = "franky-sim meshes"
            else:
                log.warning("dashboard: franky-sim's fr3.urdf in %s has none of the links %s: the FR3 "
                            "is drawn with primitives", assets, ", ".join(FR3_LINKS))
    elif not _said_no_meshes:
        _said_no_meshes = True
        log.info("dashboard: the FR3 is drawn with primitives; its meshes come from franky-sim when "
                 "it is installed (pip install franky-sim)")
    # a link franky-sim has no visual for (none, with the wheel's fr3.urdf) is drawn as primitives
    visuals = {**primitive_visuals(robot), **visuals}
    for link in robot.findall("link"):
        link.extend(visuals.get(link.get("name"), ()))
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode"), kind


def display_urdf_path(robot_cfg, assets: Path | None | str = "find",
                      directory: str | os.PathLike | None = None) -> tuple[str, str]:
    """Write :func:`display_urdf_text` once per content; (its path, what the arm is drawn with)."""
    text, kind = display_urdf_text(robot_cfg, assets)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    directory = Path(directory or Path(tempfile.gettempdir()) / "a3cqp-urdf")
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"fr3_view_{robot_cfg.tool}_{digest}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return str(path), kind
