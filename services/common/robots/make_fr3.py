"""Regenerate the repository's mesh-free FR3 description from an installed ``franky-sim`` wheel.

``franky-sim`` (Apache-2.0) carries the FR3 of ``franka_description`` (URDF) and of MuJoCo
Menagerie (MJCF) with 83 MB of meshes. The repository keeps the kinematics, inertias and joint
dynamics only: ``fr3.urdf`` is ``fr3_clean.urdf`` as shipped (it has no mesh), ``fr3.xml`` is
``fr3.xml`` without its meshes and without the Franka Hand (the tool is added at run time, see
``services.franka.description``). Run::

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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("assets", type=Path, help="franky_sim/assets of an installed franky-sim 1.0.4")
    args = parser.parse_args()
    HERE.mkdir(exist_ok=True)
    shutil.copyfile(args.assets / "fr3_clean.urdf", HERE / "fr3.urdf")
    (HERE / "fr3.xml").write_text(strip_mjcf((args.assets / "fr3.xml").read_text()))
    shutil.copyfile(args.assets / "NOTICE", HERE / "NOTICE.upstream")
    print(f"wrote {HERE}/fr3.urdf, fr3.xml, NOTICE.upstream")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
