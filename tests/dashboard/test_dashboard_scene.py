"""The 3D scene on a real Viser server with the real robot model: a robot that has not moved
(by less than ``JOINTS_DEADBAND``) is not redrawn; one that moved is."""

from __future__ import annotations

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
