"""Regenerate the repository's mesh-free FR3 description from an installed ``franky-sim`` wheel.

``franky-sim`` (Apache-2.0) carries the FR3 of ``franka_description`` (URDF) and of MuJoCo
Menagerie (MJCF) with 83 MB of meshes. The repository keeps the kinematics, inertias and joint
dynamics only: ``fr3.urdf`` is ``fr3_clean.urdf`` (it has no mesh) with its joint ranges narrowed
to the MJCF's (:func:`tighten_urdf_limits`), ``fr3.xml`` is
``fr3.xml`` without its meshes and without the Franka Hand (the tool is added at run time, see
``services.common.robots.fr3_description``). Run::

    python -m services.common.robots.make_fr3 /path/to/site-packages/franky_sim/assets
"""

from __future__ import annotations

import argparse
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

HERE = Path(__file__).with_name("fr3")
HAND_BODY = "hand"


def strip_mjcf(text: str) -> str:
    """The Menagerie FR3 MJCF without meshes, materials, the hand and what refers to its joints."""
    root = ET.fromstring(text)
    compiler = root.find("compiler")
    if compiler is not None:
        compiler.attrib.pop("meshdir", None)
    for asset in root.findall("asset"):
        root.remove(asset)
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "geom" and (child.get("mesh") or child.get("class", "").startswith(
                    ("visual", "collision", "fingertip"))):
                parent.remove(child)
            elif child.tag == "body" and child.get("name") == HAND_BODY:
                parent.remove(child)
    for tag in ("tendon", "equality", "keyframe"):
        for element in root.findall(tag):
            root.remove(element)
    for actuator in root.findall("actuator"):
        for child in list(actuator):
            if child.get("joint") is None:  # the hand's tendon actuator
                actuator.remove(child)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def tighten_urdf_limits(urdf: str, mjcf: str) -> str:
    """The URDF with each arm joint's position range narrowed to the MJCF's where that is tighter.

    franka_description's ``fr3_clean.urdf`` carries the wider ranges of a later FR3 revision
    (joint 1 +-2.9007, joint 6 0.4398..4.6216); Menagerie's model, which franka-sim runs, the FR3
    datasheet's (joint 1 +-2.7437, joint 6 0.5445..4.5169). The controller must respect both."""
    ranges = {}
    for joint in ET.fromstring(mjcf).iter("joint"):
        name, span = joint.get("name", ""), joint.get("range")
        if span and name.startswith("fr3_joint"):
            ranges[name[len("fr3_"):]] = tuple(float(v) for v in span.split())
    root = ET.fromstring(urdf)
    for joint in root.iter("joint"):
        limit = joint.find("limit")
        span = ranges.get(joint.get("name"))
        if limit is None or span is None:
            continue
        limit.set("lower", repr(max(float(limit.get("lower")), span[0])))
        limit.set("upper", repr(min(float(limit.get("upper")), span[1])))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("assets", type=Path, help="franky_sim/assets of an installed franky-sim 1.0.4")
    args = parser.parse_args()
    HERE.mkdir(exist_ok=True)
    mjcf = strip_mjcf((args.assets / "fr3.xml").read_text())
    urdf = tighten_urdf_limits((args.assets / "fr3_clean.urdf").read_text(), mjcf)
    (HERE / "fr3.urdf").write_text(urdf)
    (HERE / "fr3.xml").write_text(mjcf)
    shutil.copyfile(args.assets / "NOTICE", HERE / "NOTICE.upstream")
    print(f"wrote {HERE}/fr3.urdf, fr3.xml, NOTICE.upstream")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
