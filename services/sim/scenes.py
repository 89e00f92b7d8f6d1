"""Static scene objects and the tool's collision body, built in one PyBullet client.

Constructions follow measured probes of PyBullet at 1 kHz (docs/simulation.md): the bore is a ring of
N separate static box bodies on a static base plate (a concave mesh jitters and is slow, a compound
keeps only 16 children); the tool is a convex-hull prism with a 1e-4 m margin (a cylinder primitive
gives unreliable flat-end contact), as the collision of the URDF's ``tool`` link, shrunk by the 1 mm
margin Bullet keeps on a link's hull (measured: tip on a plate, gap 0.009 mm).  A separate body held
by a fixed constraint works too but costs ~12 us per step.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pybullet as p

SCENES = ("peg_in_hole", "polishing", "empty")


@dataclasses.dataclass
class HolePose:
    """Bore axis: ``mouth`` is the centre of the bore's top face, ``axis`` the unit vector out of it."""

    mouth: np.ndarray
    quat: tuple          # xyzw, the block's orientation (identity = axis along +z of W)
    axis: np.ndarray
    depth: float
    diameter: float


@dataclasses.dataclass
class SceneBodies:
    names: dict = dataclasses.field(default_factory=dict)     # body id -> name
    hole: HolePose | None = None
    hole_bodies: tuple = ()
    plate: int | None = None
    plate_top: float | None = None
    plate_center: tuple | None = None
    table: int | None = None


def _static_box(cid: int, half: tuple, pos, quat=(0, 0, 0, 1), rgba=(0.6, 0.6, 0.6, 1)) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=cid)
    return p.createMultiBody(0.0, col, vis, basePosition=list(pos), baseOrientation=list(quat),
                             physicsClientId=cid)


def build_table(cid: int, cfg, scene: SceneBodies) -> None:
    sx, sy = cfg.table_size
    thickness = 0.05
    pos = (0.25, 0.0, cfg.table_height - thickness / 2)
    scene.table = _static_box(cid, (sx / 2, sy / 2, thickness / 2), pos, rgba=(0.45, 0.35, 0.25, 1))
    scene.names[scene.table] = "table"


def _rotate(quat, v) -> np.ndarray:
    m = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    return m @ np.asarray(v, dtype=float)


def hole_perturbation(cfg_peg, rng: np.random.Generator, hole_offset) -> tuple[np.ndarray, tuple]:
    """(translation offset (3), orientation quat) of the hole block from the nominal.

    ``hole_offset`` overrides the seeded draw: (dx, dy), (dx, dy, dz) or (dx, dy, dz, tilt_x, tilt_y)
    with the tilts in radians about the W axes (through the bore mouth).
    """
    if hole_offset is not None:
        off = [float(v) for v in hole_offset]
        if len(off) not in (2, 3, 5) or not all(math.isfinite(v) for v in off):
            raise ValueError(f"hole_offset must be 2, 3 or 5 finite numbers, got {hole_offset!r}")
        off += [0.0] * (5 - len(off))
        quat = p.getQuaternionFromEuler([off[3], off[4], 0.0])
        return np.array(off[:3]), tuple(quat)
    off = seeded_hole_offset(cfg_peg, rng)
    quat = p.getQuaternionFromEuler([off[3], off[4], 0.0])
    return np.array(off[:3]), tuple(quat)


def seeded_hole_offset(cfg_peg, rng: np.random.Generator) -> tuple[float, float, float, float, float]:
    """Where the block is clamped: (dx, dy, 0, tilt_x, tilt_y) [m, rad], uniform in the disc of
    ``position_error`` and tilted |N(tilt_deg, tilt_sd_deg)| about a random horizontal axis."""
    radius = cfg_peg.position_error * math.sqrt(rng.uniform())
    angle = rng.uniform(0.0, 2 * math.pi)
    tilt = math.radians(abs(rng.normal(cfg_peg.tilt_deg, cfg_peg.tilt_sd_deg)))
    phi = rng.uniform(0.0, 2 * math.pi)
    return (radius * math.cos(angle), radius * math.sin(angle), 0.0,
            tilt * math.cos(phi), tilt * math.sin(phi))


def build_hole(cid: int, cfg, scene: SceneBodies, offset: np.ndarray, quat) -> None:
    """The block: base plate on the table and N static boxes whose inner faces are the bore's flats."""
    pc = cfg.peg
    mouth = np.array([pc.hole_xy[0], pc.hole_xy[1], pc.mouth_height]) + offset
    radius = pc.hole_diameter / 2
    t = pc.ring_thickness
    n = pc.ring_boxes
    half_w = (radius + t) * math.tan(math.pi / n)
    bodies = []
    # base plate: its top is the bottom of the bore
    plate_c = _rotate(quat, (0, 0, -pc.hole_depth - pc.plate_thickness / 2)) + mouth
    half = (pc.plate_size / 2, pc.plate_size / 2, pc.plate_thickness / 2)
    bodies.append(_static_box(cid, half, plate_c, quat, rgba=(0.35, 0.35, 0.4, 1)))
    scene.names[bodies[-1]] = "hole_plate"
    riser_top = pc.mouth_height - pc.hole_depth - pc.plate_thickness - 0.01   # under the tilted plate
    if riser_top - cfg.table_height > 0.005:
        half = (pc.plate_size / 2, pc.plate_size / 2, (riser_top - cfg.table_height) / 2)
        pos = (pc.hole_xy[0], pc.hole_xy[1], (riser_top + cfg.table_height) / 2)
        riser = _static_box(cid, half, pos, rgba=(0.2, 0.25, 0.3, 1))
        scene.names[riser] = "vise"
    for k in range(n):
        theta = 2 * math.pi * k / n
        local = (math.cos(theta) * (radius + t / 2), math.sin(theta) * (radius + t / 2), -pc.hole_depth / 2)
        q_local = p.getQuaternionFromEuler([0, 0, theta])
        _, q_box = p.multiplyTransforms((0, 0, 0), quat, (0, 0, 0), q_local)
        centre = _rotate(quat, local) + mouth
        body = _static_box(cid, (t / 2, half_w, pc.hole_depth / 2), centre, q_box, rgba=(0.5, 0.5, 0.55, 1))
        bodies.append(body)
        scene.names[body] = f"hole_wall_{k:02d}"
    for body in bodies:
        p.changeDynamics(body, -1, lateralFriction=cfg.physics.friction, physicsClientId=cid)
    scene.hole = HolePose(mouth=mouth, quat=tuple(quat), axis=_rotate(quat, (0, 0, 1)),
                          depth=pc.hole_depth, diameter=pc.hole_diameter)
    scene.hole_bodies = tuple(bodies)


def build_plate(cid: int, cfg, scene: SceneBodies) -> None:
    pc = cfg.polish
    sx, sy, sz = pc.plate_size
    pos = (pc.plate_xy[0], pc.plate_xy[1], pc.top_height - sz / 2)
    scene.plate = _static_box(cid, (sx / 2, sy / 2, sz / 2), pos, rgba=(0.8, 0.65, 0.4, 1))
    support = pc.top_height - sz - cfg.table_height
    if support > 0.005:
        centre = (pos[0], pos[1], cfg.table_height + support / 2)
        body = _static_box(cid, (sx / 2 - 0.02, sy / 2 - 0.02, support / 2), centre, rgba=(0.3, 0.3, 0.3, 1))
        scene.names[body] = "plate_support"
    p.changeDynamics(scene.plate, -1, lateralFriction=pc.friction, physicsClientId=cid)
    scene.names[scene.plate] = "plate"
    scene.plate_top = pc.top_height
    scene.plate_center = pos


def prism_vertices(radius: float, length: float, sides: int) -> list[list[float]]:
    """A ``sides``-gon prism, circumradius ``radius``, centred on its axis z, z in [-L/2, L/2]."""
    verts = []
    for z in (-length / 2, length / 2):
        for k in range(sides):
            a = 2 * math.pi * (k + 0.5) / sides
            verts.append([radius * math.cos(a), radius * math.sin(a), z])
    return verts


URDF_HULL_MARGIN = 1e-3   # Bullet keeps this margin on a URDF link's convex hull (measured: changeDynamics
                          # does not reach it), so the hull is shrunk by it and the true size is exact


def write_prism_obj(path: str, radius: float, length: float, sides: int) -> None:
    """An OBJ prism centred on its origin (the tool link's centre of mass)."""
    verts = prism_vertices(radius, length, sides)
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in verts]
    n = sides
    lines.append("f " + " ".join(str(n - i) for i in range(n)))
    lines.append("f " + " ".join(str(n + i + 1) for i in range(n)))
    for i in range(n):
        j = (i + 1) % n
        lines.append(f"f {i + 1} {j + 1} {n + j + 1} {n + i + 1}")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def sim_urdf_path(robot_cfg, sides: int) -> str:
    """The shared robot URDF plus, on the ``tool`` link only, the tool's collision prism.

    Everything else (links, joints, inertias) is the text of ``robot_description.build_urdf_text``,
    so the simulated robot is the controller's model.
    """
    from services.common.robot_description import TOOL_LINK, build_urdf_text, tool_geometry

    diameter, length, _ = tool_geometry(robot_cfg)
    text = build_urdf_text(robot_cfg)
    digest = hashlib.sha256(f"{text}{sides}{URDF_HULL_MARGIN}".encode()).hexdigest()[:12]
    directory = Path(tempfile.gettempdir()) / "a3cqp-urdf"
    directory.mkdir(parents=True, exist_ok=True)
    urdf = directory / f"sim_panda_{robot_cfg.tool}_{digest}.urdf"
    if urdf.exists():
        return str(urdf)
    obj = directory / f"sim_tool_{digest}.obj"
    tmp = obj.with_suffix(f".{os.getpid()}.tmp")
    write_prism_obj(str(tmp), diameter / 2 - URDF_HULL_MARGIN, length - 2 * URDF_HULL_MARGIN, sides)
    os.replace(tmp, obj)
    tag = f'<link name="{TOOL_LINK}">'
    assert tag in text, "robot description changed: no tool link"
    collision = (f'{tag}<collision><origin xyz="0 0 {length / 2}" rpy="0 0 0"/><geometry>'
                 f'<mesh filename="{obj}"/></geometry></collision>')
    text = text.replace(tag, collision, 1)
    tmp = urdf.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, urdf)
    return str(urdf)
