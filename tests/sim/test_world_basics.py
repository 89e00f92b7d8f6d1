"""Robot model, torque interface, scenes and determinism."""

import math

import numpy as np
import pybullet as p
import pytest

from services.sim.drive import TipImpedance
from services.sim.world import N_ARM, SimWorld, validate_torque


@pytest.mark.parametrize("scene", ["empty", "peg_in_hole", "polishing"])
def test_gravity_compensation_holds_the_arm(make_world, scene):
    overrides = {"robot": {"tool": "polisher"}} if scene == "polishing" else None
    world = make_world(overrides)
    world.reset(scene, seed=0)
    x0, _ = world.tcp_pose()
    for _ in range(2000):                      # 2 s
        world.step(world.gravity_torque())
    drift = np.linalg.norm(world.tcp_pose()[0] - x0)
    assert drift < 1e-3
    assert world.step_count == 2000 and math.isclose(world.sim_time, 2.0)


def test_brake_stops_a_moving_arm(make_world):
    world = make_world()
    world.reset("empty", seed=0)
    for _ in range(100):                       # shove the arm
        world.step(world.gravity_torque() + np.array([20.0, 0, 0, -20.0, 0, 0, 0]))
    assert np.abs(world.joint_state()[1]).max() > 0.1
    for _ in range(1000):
        world.step(world.brake_torque())
    assert np.abs(world.joint_state()[1]).max() < 1e-2


@pytest.mark.parametrize("scene", ["empty", "peg_in_hole", "polishing"])
def test_reset_pose_is_ready_and_tool_is_clear(make_world, cfg, scene):
    overrides = {"robot": {"tool": "polisher"}} if scene == "polishing" else None
    world = make_world(overrides)
    world.reset(scene, seed=3)
    q, dq, tau_ext = world.joint_state()
    np.testing.assert_allclose(q, cfg.robot.q_ready)
    assert not dq.any()
    assert world.tool_tilt_deg() < 0.01
    for _ in range(200):
        world.step(world.brake_torque())
    assert not p.getContactPoints(bodyA=world.robot, physicsClientId=world.cid)
    assert not world.ft_wrench().any() and not world.joint_state()[2].any()
    names = [name for name, _pos, _quat in world.scene_poses()]
    if scene == "peg_in_hole":
        assert sum(n.startswith("hole_wall_") for n in names) == 16
        mouth, _ = world.hole_pose()
        tip, _ = world.tcp_pose()
        assert tip[2] - mouth[2] > 0.1 and np.linalg.norm(tip[:2] - mouth[:2]) < 1e-3
    if scene == "polishing":
        assert world.plate_pose() is not None and "plate" in names


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros(8), [0.0] * 6 + [math.nan], [math.inf] + [0.0] * 6,
                                 "abc", None, [[0.0] * 7]])
def test_bad_torque_is_rejected_with_value_error(make_world, bad):
    world = make_world()
    world.reset("empty", seed=0)
    with pytest.raises(ValueError):
        validate_torque(bad)
    with pytest.raises(ValueError):
        world.step(bad)
    assert world.step_count == 0


def test_torque_is_clamped_to_the_limits(make_world, cfg):
    a, b = make_world(), make_world()
    a.reset("empty", seed=0)
    b.reset("empty", seed=0)
    limit = np.asarray(cfg.robot.tau_max)
    for _ in range(20):
        a.step(np.full(N_ARM, 1000.0))
        b.step(limit)
    np.testing.assert_array_equal(a.joint_state()[0], b.joint_state()[0])


def _run(world, seed, hole_offset=None):
    """A seeded command sequence that ends with the peg in contact with the hole."""
    world.reset("peg_in_hole", seed=seed, hole_offset=hole_offset)
    rng = np.random.default_rng(seed)
    drv = TipImpedance(world)
    x0, quat0 = world.tcp_pose()
    mouth, _ = world.hole_pose()
    trace = []
    for k in range(900):
        xd = np.array([mouth[0] + 0.002, mouth[1], x0[2] + min(1.0, k / 600) * (mouth[2] - 0.01 - x0[2])])
        world.step(drv.torque(xd, quat0) + rng.normal(0.0, 0.2, N_ARM))
        if k % 10 == 0:
            world.apply_operator_wrench(rng.normal(0.0, 2.0, 6), duration_steps=5)
        q, dq, tau_ext = world.joint_state()
        trace.append(np.concatenate((q, dq, tau_ext, world.ft_wrench())))
    return np.array(trace)


def test_same_seed_and_commands_are_bit_for_bit_identical(make_world):
    a, b = make_world(), make_world()
    ta = _run(a, seed=7)
    tb = _run(b, seed=7)
    assert np.abs(ta[-1, 21:]).max() > 1.0          # the run did end in contact
    assert ta.tobytes() == tb.tobytes()
    assert _run(a, seed=7).tobytes() == ta.tobytes()  # and again after a reset of the same world


def test_hole_perturbation_is_seeded(make_world):
    world = make_world({"sim": {"peg": {"position_error": 0.01, "tilt_deg": 3.0, "tilt_sd_deg": 0.0}}})
    poses = []
    for seed in (1, 1, 2):
        world.reset("peg_in_hole", seed=seed)
        mouth, quat = world.hole_pose()
        poses.append(np.concatenate((mouth, quat)))
    assert np.array_equal(poses[0], poses[1]) and not np.array_equal(poses[0], poses[2])
    nominal = np.array([0.307, 0.0])
    for pose in poses:
        assert np.linalg.norm(pose[:2] - nominal) <= 0.01
        tilt = math.degrees(2 * math.acos(min(1.0, abs(pose[6]))))
        assert tilt == pytest.approx(3.0, abs=1e-3)  # |N(3, 0)|: the clamp's tilt (x-y Euler angles)
    world.reset("peg_in_hole", seed=5, hole_offset=(0.004, -0.002))
    np.testing.assert_allclose(world.hole_pose()[0][:2], nominal + [0.004, -0.002])
    with pytest.raises(ValueError):
        world.reset("peg_in_hole", seed=5, hole_offset=(0.0,))
    with pytest.raises(ValueError):
        world.reset("moon", seed=0)


def test_two_worlds_coexist(make_world):
    a, b = make_world(), make_world()
    a.reset("empty", seed=0)
    b.reset("peg_in_hole", seed=0)
    assert a.cid != b.cid
    for _ in range(10):
        a.step(np.full(N_ARM, 5.0))
        b.step(b.gravity_torque())
    assert not np.allclose(a.joint_state()[0], b.joint_state()[0])
    assert isinstance(a, SimWorld)
