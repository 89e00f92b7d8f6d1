"""The 3D view: the robot (the Panda from the sim's URDF, or the FR3 of :mod:`fr3_view`), the scene
boxes, x_d and the tcp as frames, and the f_env / f_ope / f* arrows at the tool tip."""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

import numpy as np

from services.common.robot_description import urdf_path
from services.common.robots.fr3_description import franka_config

log = logging.getLogger("a3cqp.dashboard")

# arrow colours (RGB 0-255); the GUI legend says the same
ARROW_COLOURS = {"f_env": (230, 120, 20), "f_ope": (200, 40, 200), "f_star": (20, 170, 220)}
ARROW_ORDER = ("f_env", "f_ope", "f_star")


def xyzw_to_wxyz(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.array([q[3], q[0], q[1], q[2]])


def quat_to_rot(q_xyzw) -> np.ndarray:
    x, y, z, w = (float(v) for v in q_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def strip_package(fname: str, base: Path) -> str:
    """yourdfpy filename handler: pybullet-style ``package://`` paths, relative or absolute."""
    if fname.startswith("package://"):
        fname = fname[len("package://"):]
    if fname.startswith("file://"):
        fname = fname[len("file://"):]
    return fname if os.path.isabs(fname) else str(base / fname)


def force_arrows(pos, quat_xyzw, f_env_L, f_ope_L, f_star_W, scale: float) -> np.ndarray:
    """(3, 2, 3) arrow segments at the tool tip: f_env and f_ope (given in L = tcp axes, rotated to W)
    and f* (QP 24b, already W axes).  A zero force gets a 1 mm stub (a zero-length arrow has no
    direction)."""
    rot = quat_to_rot(quat_xyzw)
    p0 = np.asarray(pos, dtype=float)
    forces = (rot @ np.asarray(f_env_L[:3]), rot @ np.asarray(f_ope_L[:3]), np.asarray(f_star_W[:3]))
    out = np.zeros((3, 2, 3))
    for i, f in enumerate(forces):
        vec = f * scale
        if np.linalg.norm(vec) < 1e-3:
            vec = np.array([0.0, 0.0, 1e-3])
        out[i, 0], out[i, 1] = p0, p0 + vec
    return out


def box_colour(name: str) -> tuple[int, int, int]:
    if name == "table":
        return (115, 90, 64)
    if name.startswith("hole_wall") or name == "hole_plate":
        return (150, 155, 165)
    if name == "vise":
        return (90, 95, 105)
    if name == "plate":
        return (205, 165, 100)
    return (140, 140, 140)


JOINTS_DEADBAND = 1e-4  # rad (a tenth of a millimetre at the tool): below it the robot is not redrawn


ROBOTS = ("sim", "franka")


class Scene3D:
    """Scene nodes of one Viser server.  ``robot``: ``sim`` (the Panda of ``cfg.robot``) or ``franka``
    (the FR3: ``franka_config(cfg).robot``, drawn with franky-sim's meshes or with primitives)."""

    def __init__(self, server, cfg, dcfg, robot: str = "sim"):
        if robot not in ROBOTS:
            raise ValueError(f"robot must be one of {ROBOTS}, not {robot!r}")
        self.server, self.cfg, self.dcfg, self.robot = server, cfg, dcfg, robot
        self.robot_cfg = franka_config(cfg).robot if robot == "franka" else cfg.robot
        self.robot_visuals = "meshes"  # the FR3: "franky-sim meshes" or "primitives"
        self.scene_name: str | None = None
        self.boxes: dict[str, object] = {}
        self._drawn_q: np.ndarray | None = None
        server.scene.set_up_direction("+z")
        server.initial_camera.position = (1.25, -1.05, 0.85)
        server.initial_camera.look_at = (0.3, 0.0, 0.3)
        server.scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1, position=(0.0, 0.0, -0.001))
        # The 3D robot (yourdfpy, trimesh, its meshes: seconds of CPU) loads in the background: the
        # dashboard serves and is healthy at once, the robot shows up when it is there.
        self.urdf = None          # the ViserUrdf, once loaded
        self.urdf_model = None    # its yourdfpy URDF (links, visuals)
        self.robot_error = None
        self.robot_loaded = threading.Thread(target=self._load_robot_in_background, daemon=True,
                                             name="dashboard-urdf")
        self.robot_loaded.start()
        self.target = server.scene.add_frame("/x_d", axes_length=0.12, axes_radius=0.004,
                                             origin_radius=0.008, visible=False)
        self.tcp = server.scene.add_frame("/tcp", axes_length=0.06, axes_radius=0.002,
                                          origin_radius=0.004, visible=False)
        colours = np.array([ARROW_COLOURS[k] for k in ARROW_ORDER], dtype=np.uint8)
        zero = force_arrows((0, 0, 0), (0, 0, 0, 1), [0] * 6, [0] * 6, [0] * 6, 1.0)
        self.arrows = server.scene.add_arrows("/forces", points=zero,
                                              colors=colours, shaft_radius=0.004, head_radius=0.01,
                                              head_length=0.02, visible=False)
        self.handle = None

    def _load_robot_in_background(self) -> None:
        self.urdf = self._load_robot()

    def _load_robot(self):
        try:
            import yourdfpy
            from viser.extras import ViserUrdf
        except ImportError as exc:  # viser[urdf] extra missing: say so in the log and the GUI
            log.error("dashboard: no 3D robot (%s); install yourdfpy", exc)
            self.robot_error = f"no 3D robot: {exc}"
            return None
        try:
            path = Path(self._urdf_path())
            urdf = yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True,
                                      filename_handler=lambda fname: strip_package(fname, path.parent))
        except Exception as exc:  # noqa: BLE001 - the rest of the dashboard still works
            log.exception("dashboard: the robot's URDF (--robot %s) did not load", self.robot)
            self.robot_error = f"no 3D robot: {exc!r}"
            return None
        self.robot_error = None
        self.urdf_model = urdf
        robot = ViserUrdf(self.server, urdf, root_node_name="/fr3" if self.robot == "franka" else "/panda")
        robot.update_cfg(np.asarray(self.robot_cfg.q_ready, dtype=float))
        return robot

    def _urdf_path(self) -> str:
        if self.robot != "franka":
            return urdf_path(self.robot_cfg)
        from services.dashboard.fr3_view import display_urdf_path

        path, self.robot_visuals = display_urdf_path(self.robot_cfg)
        return path

    # -- updates (render thread) --------------------------------------------------------------
    def set_joints(self, q) -> None:
        """The robot's joints; a robot that has not moved by ``JOINTS_DEADBAND`` since the last drawn
        pose is not redrawn (each redraw sends every link's pose to every browser)."""
        if self.urdf is None or len(q) != 7:
            return
        q = np.asarray(q, dtype=float)
        if self._drawn_q is not None and np.max(np.abs(q - self._drawn_q)) < JOINTS_DEADBAND:
            return
        self.urdf.update_cfg(q)
        self._drawn_q = q

    def set_status(self, msg) -> None:
        if len(msg.target.position) == 3 and len(msg.target.quaternion) == 4:
            self.target.position = tuple(msg.target.position)
            self.target.wxyz = xyzw_to_wxyz(msg.target.quaternion)
            self.target.visible = True
        if len(msg.pose.position) == 3 and len(msg.pose.quaternion) == 4:
            self.tcp.position = tuple(msg.pose.position)
            self.tcp.wxyz = xyzw_to_wxyz(msg.pose.quaternion)
            self.tcp.visible = True
            if len(msg.f_env_local) == 6 and len(msg.f_ope_local) == 6 and len(msg.f_star) == 6:
                self.arrows.points = force_arrows(msg.pose.position, msg.pose.quaternion, msg.f_env_local,
                                                  msg.f_ope_local, msg.f_star,
                                                  self.dcfg.force_scale).astype(np.float32)
                self.arrows.visible = True

    def set_scene(self, msg) -> None:
        """Show the scene of a ScenePoses message: each static body a box of its sent size, at its
        pose (rebuilt when the scene changes; a body the sim sent no size for is not drawn)."""
        if msg.scene != self.scene_name:
            for box in self.boxes.values():
                box.remove()
            self.boxes.clear()
            self.scene_name = msg.scene
        for obj in msg.objects:
            if len(obj.half_extents) != 3 or len(obj.pose.position) != 3 or len(obj.pose.quaternion) != 4:
                continue
            box = self.boxes.get(obj.name)
            wxyz, pos = xyzw_to_wxyz(obj.pose.quaternion), tuple(obj.pose.position)
            if box is None:
                dims = tuple(2.0 * h for h in obj.half_extents)
                self.boxes[obj.name] = self.server.scene.add_box(
                    f"/scene/{obj.name}", color=box_colour(obj.name), dimensions=dims, wxyz=wxyz,
                    position=pos)
            else:
                box.position, box.wxyz = pos, wxyz
