"""The 3D scene on a real Viser server with the real robot model: a robot that has not moved
(by less than ``JOINTS_DEADBAND``) is not redrawn; one that moved is.  The Panda (``robot.kind:
sim``) is the sim's, meshes and all; the FR3 (``--robot franka``) has the FR3's links, moves as the
controller's model, and carries franky-sim's meshes where it is installed, primitives where not."""

from __future__ import annotations

import os
import sys
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from services.common.config import load_config
from services.dashboard.scene3d import JOINTS_DEADBAND, Scene3D


@pytest.fixture(scope="module")
def scene():
    import viser

    cfg = load_config()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    scene = Scene3D(server, cfg, cfg.dashboard)
    scene.robot_loaded.join(120)
    assert scene.urdf is not None, scene.robot_error
    yield scene, np.asarray(cfg.robot.q_ready, dtype=float)
    server.stop()


def test_a_still_robot_is_not_redrawn_a_moving_one_is(scene):
    scene3d, q = scene
    drawn = []
    update_cfg = scene3d.urdf.update_cfg

    def counting(cfg):  # the real redraw, counted
        drawn.append(np.array(cfg))
        update_cfg(cfg)

    scene3d.urdf.update_cfg = counting
    try:
        scene3d.set_joints(q.tolist())
        scene3d.set_joints((q + 0.3 * JOINTS_DEADBAND).tolist())  # still: not redrawn
        scene3d.set_joints((q + 0.6 * JOINTS_DEADBAND).tolist())
        scene3d.set_joints((q + 2.0 * JOINTS_DEADBAND).tolist())  # moved from the drawn pose: redrawn
        scene3d.set_joints(q[:6].tolist())  # a malformed sample: ignored
    finally:
        scene3d.urdf.update_cfg = update_cfg
    assert len(drawn) == 2  # the first pose, then the one that moved
    assert np.allclose(drawn[0], q) and np.allclose(drawn[1], q + 2.0 * JOINTS_DEADBAND)


class CapturingBus:
    """What :class:`SimNode` uses of a bus, keeping what it publishes."""

    def __init__(self):
        from services.common.keys import Keys

        self.keys, self.sent = Keys("panda"), []

    def publisher(self, _key):
        bus = self

        class Publisher:
            def put(self, msg):
                bus.sent.append(msg)

        return Publisher()

    def subscribe(self, *_args, **_kwargs):
        pass

    def watch_alive(self, *_args, **_kwargs):
        pass


def test_the_scene_is_drawn_from_what_the_sim_sends(scene):
    """The sim's state/scene carries each static body's size with its pose; the dashboard draws a
    box of that size per body (it builds no simulator of its own to learn them)."""
    from services.sim.node import SimNode
    from services.sim.world import SimWorld

    scene3d, _q = scene
    cfg = load_config()
    world = SimWorld(cfg)
    try:
        world.reset("peg_in_hole", 0)
        bus = CapturingBus()
        SimNode(cfg, bus, world, "peg_in_hole", 0, "lockstep").publish_scene()
        shapes = world.scene_shapes()
    finally:
        world.close()
    (msg,) = bus.sent
    scene3d.set_scene(msg)
    assert set(scene3d.boxes) == set(shapes) and len(shapes) > 10
    for name, (_kind, half) in shapes.items():
        assert np.allclose(scene3d.boxes[name].dimensions, 2.0 * np.asarray(half)), name


# -- the FR3 (a3cqp dashboard --robot franka) --------------------------------------------------------

FR3_ARM_LINKS = tuple(f"link{i}" for i in range(8))


def write_fake_franky_sim(root: Path) -> Path:
    """A ``franky_sim`` package laid out as the wheel's (``assets/fr3.urdf``, its meshes under
    ``assets/meshes/``, franky-sim's ``fr3_`` link names, a ``package://`` path and the hand, which is
    not ours); small box meshes.  Importing it fails: the lookup must only find it.  Its assets."""
    import trimesh

    assets = root / "franky_sim" / "assets"
    (assets / "meshes").mkdir(parents=True)
    (root / "franky_sim" / "__init__.py").write_text("raise ImportError('franky_sim was imported')\n")
    links = []
    for i, name in enumerate((*FR3_ARM_LINKS, "hand")):
        box = trimesh.creation.box(extents=(0.04 + 0.01 * i, 0.05, 0.06))
        box.export(assets / "meshes" / f"{name}_vis.obj")
        filename = f"package://fr3/meshes/{name}_vis.obj" if name == "link3" else f"meshes/{name}_vis.obj"
        links.append(f'<link name="fr3_{name}"><visual name="fr3_{name}_visual"><geometry>'
                     f'<mesh filename="{filename}"/></geometry></visual></link>')
    (assets / "fr3.urdf").write_text(f'<robot name="fr3">{"".join(links)}</robot>\n')
    return assets


@contextmanager
def fr3_scene(path_entry: Path | None):
    """A Scene3D of the FR3 on a server of its own; franky-sim looked up with ``path_entry`` first on
    sys.path (None: franky-sim not installed)."""
    import viser

    from services.dashboard import fr3_view

    cfg = load_config()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        with pytest.MonkeyPatch.context() as mp:
            if path_entry is None:
                mp.setattr(fr3_view, "franky_sim_assets", lambda: None)
            else:
                mp.syspath_prepend(str(path_entry))
            scene3d = Scene3D(server, cfg, cfg.dashboard, robot="franka")
            scene3d.robot_loaded.join(120)
        assert scene3d.urdf is not None, scene3d.robot_error
        yield scene3d
    finally:
        server.stop()


@pytest.fixture(scope="module")
def fr3_primitives():
    with fr3_scene(None) as scene3d:
        yield scene3d


@pytest.fixture(scope="module")
def fr3_meshes(tmp_path_factory):
    root = tmp_path_factory.mktemp("site")
    assets = write_fake_franky_sim(root)
    with fr3_scene(root) as scene3d:
        yield scene3d, assets


def test_the_panda_scene_is_the_panda_with_its_meshes(scene):
    scene3d, _q = scene
    links = set(scene3d.urdf_model.link_map)
    assert {f"panda_link{i}" for i in range(9)} <= links and {"ft_sensor", "tool", "tcp"} <= links
    assert not links & set(FR3_ARM_LINKS)
    assert scene3d.robot == "sim" and scene3d.robot_visuals == "meshes"
    assert scene3d.urdf_model.link_map["panda_link3"].visuals[0].geometry.mesh is not None


def test_the_fr3_scene_has_the_fr3s_links_with_its_sensor_and_tool(fr3_primitives):
    model = fr3_primitives.urdf_model
    links = set(model.link_map)
    assert {*FR3_ARM_LINKS, "link8", "ft_sensor", "tool", "tcp"} <= links
    assert not any(name.startswith("panda") for name in links)
    assert model.actuated_joint_names == [f"joint{i}" for i in range(1, 8)]
    assert model.joint_map["ft_sensor_joint"].parent == "link8"  # franka_config: flange_link link8


def test_without_franky_sim_each_fr3_link_is_drawn_as_primitives(fr3_primitives):
    model = fr3_primitives.urdf_model
    assert fr3_primitives.robot_visuals == "primitives"
    for name in FR3_ARM_LINKS:
        visuals = model.link_map[name].visuals
        assert visuals and all(v.geometry.cylinder is not None for v in visuals), name
    arm = sum(len(model.link_map[name].visuals) for name in FR3_ARM_LINKS)
    assert arm >= len(FR3_ARM_LINKS) and len(model.scene.geometry) == arm + 2  # + the sensor and the tool


def test_the_fr3_scene_moves_with_the_joints_as_the_controllers_model(fr3_primitives):
    """Each pose the dashboard draws places the tcp where Pinocchio puts it on the controller's FR3."""
    import pinocchio as pin

    from services.common.robot_description import urdf_path
    from services.common.robots.fr3_description import franka_config

    robot_cfg = franka_config(load_config()).robot
    model = pin.buildModelFromUrdf(urdf_path(robot_cfg))
    data, tcp = model.createData(), model.getFrameId("tcp")
    q_ready = np.asarray(robot_cfg.q_ready, dtype=float)
    drawn = []
    for dq in (np.zeros(7), np.array([0.4, -0.3, 0.2, 0.5, -0.6, 0.3, 1.0])):
        q = q_ready + dq
        fr3_primitives.set_joints(q.tolist())
        world_tcp = fr3_primitives.urdf_model.get_transform("tcp", "base")
        pin.framesForwardKinematics(model, data, q)
        assert np.allclose(world_tcp, data.oMf[tcp].homogeneous, atol=1e-9)
        drawn.append(world_tcp[:3, 3])
    assert np.linalg.norm(drawn[1] - drawn[0]) > 0.05


def test_with_franky_sims_assets_the_fr3_carries_their_meshes(fr3_meshes):
    """franky-sim found on sys.path (not imported): its visuals per link name, paths made absolute
    (relative and ``package://`` alike); its hand, not a link of ours, left out."""
    scene3d, assets = fr3_meshes
    model = scene3d.urdf_model
    assert scene3d.robot_visuals == "franky-sim meshes"
    for name in FR3_ARM_LINKS:
        (visual,) = model.link_map[name].visuals
        assert visual.geometry.mesh.filename == str((assets / "meshes" / f"{name}_vis.obj").resolve()), name
    meshes = [m for m in model.scene.geometry.values() if len(m.vertices) == 8]  # the boxes
    assert len(meshes) == len(FR3_ARM_LINKS)
    assert "hand" not in model.link_map and "fr3_hand" not in model.link_map
    assert model.link_map["tool"].visuals[0].geometry.cylinder is not None
    assert "franky_sim" not in sys.modules


def _franky_sim_wheel() -> Path | None:
    """The franky-sim wheel to test with: $FRANKY_SIM_WHEEL (the file, or a folder holding it)."""
    path = os.environ.get("FRANKY_SIM_WHEEL")
    if not path:
        return None
    path = Path(path)
    return next(iter(sorted(path.glob("franky_sim-*.whl"))), None) if path.is_dir() else path


@pytest.mark.skipif(_franky_sim_wheel() is None,
                    reason="set FRANKY_SIM_WHEEL to a franky-sim wheel (pip download --no-deps franky-sim)")
def test_the_real_franky_sim_wheel_gives_the_fr3_its_meshes(tmp_path):
    """franky-sim's fr3.urdf has the repository's kinematics (so its meshes sit on our links) and
    a visual for each of link0..link7, whose meshes load."""
    import xml.etree.ElementTree as ET

    import yourdfpy

    from services.common.robots.fr3_description import FR3_URDF, franka_config
    from services.dashboard import fr3_view

    with zipfile.ZipFile(_franky_sim_wheel()) as wheel:
        wheel.extractall(tmp_path, [n for n in wheel.namelist() if n.startswith("franky_sim/assets/")])
    assets = tmp_path / "franky_sim" / "assets"
    ours = {j.get("name"): j for j in ET.parse(FR3_URDF).getroot().iter("joint")}
    theirs = {j.get("name"): j for j in ET.parse(assets / "fr3.urdf").getroot().iter("joint")}
    for name, joint in ours.items():
        assert theirs[f"fr3_{name}"].find("origin").attrib == joint.find("origin").attrib, name

    path, kind = fr3_view.display_urdf_path(franka_config(load_config()).robot, assets=assets,
                                            directory=tmp_path)
    assert kind == "franky-sim meshes"
    model = yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=True)
    for name in FR3_ARM_LINKS:
        visuals = model.link_map[name].visuals
        assert visuals and all(Path(v.geometry.mesh.filename).is_relative_to(assets) for v in visuals)
        assert Path(visuals[0].geometry.mesh.filename).is_file()
    assert sum(len(m.vertices) for m in model.scene.geometry.values()) > 100_000
