"""F/T sensor and joint torque sensing, validated against the physics they come from."""

import numpy as np
import pybullet as p
import pytest

from services.sim import sensors
from services.sim.drive import TipImpedance
from services.sim.world import OPERATOR_LINK


def _press(world, target, force, steps=3000, ramp=1200, average=500):
    """Bring the tip to ``target``, press down with ``force`` (feed-forward); return the means over
    the last ``average`` steps of the F/T reading, tau_ext and the torque the joints push with.

    Averaged because a flat face resting on a flat plate rocks between Bullet's contact points:
    the lateral F/T components and tau_ext fluctuate by up to ~20 % of the normal force step to step.
    """
    drv = TipImpedance(world)
    x0, quat0 = world.tcp_pose()
    rows = []
    for k in range(steps):
        s = min(1.0, k / ramp)
        ff = (0.0, 0.0, -force * min(1.0, max(0.0, (k - ramp) / 300)))
        tau = drv.torque(x0 + s * (np.asarray(target) - x0), quat0, ff)
        q, dq, _ = world.joint_state()
        pushed = tau - world.gravity_torque(q) - world.scfg.physics.joint_damping * dq
        world.step(tau)
        if k >= steps - average:
            rows.append(np.concatenate((world.ft_wrench(), world.joint_state()[2], pushed)))
    mean = np.mean(rows, axis=0)
    return mean[:6], mean[6:13], mean[13:]


def test_ft_reads_zero_with_a_free_tool(make_world):
    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.0, 0.0))  # the nominal, untilted bore
    drv = TipImpedance(world)
    x0, quat0 = world.tcp_pose()
    for k in range(500):                      # accelerating and moving: inertia must not show
        world.step(drv.torque(x0 + [0.05 * np.sin(k / 50), 0.0, 0.02], quat0))
        assert not world.ft_wrench().any()


@pytest.mark.parametrize("force", [10.0, 20.0])
def test_ft_reads_the_pressing_force_on_the_plate(make_world, force):
    world = make_world({"robot": {"tool": "polisher"}})
    world.reset("polishing", seed=0)
    top, _ = world.plate_pose()
    x0, _ = world.tcp_pose()
    ft, tau_ext, pushed = _press(world, [x0[0], x0[1], top[2]], force)
    assert ft[2] == pytest.approx(-force, rel=0.05)       # sensor z points out of the flange, down
    truth = world.truth()
    assert truth["plate_contact"] and truth["plate_force_n"] == pytest.approx(force, rel=0.25)
    q = world.joint_state()[0]
    jac = sensors.jacobian(world.cid, world.robot, world.tcp_link, q.tolist())
    pinv_jt = np.linalg.pinv(jac.T)
    # the force the arm pushes the tip with (statics) is what the sensor feels, reversed: the lateral
    # part is the spring force that static friction holds
    _, quat = world.link_pose(world.tool_link)
    rot = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    f_push = (pinv_jt @ pushed)[:3]
    np.testing.assert_allclose(rot @ ft[:3], -f_push, atol=0.05 * force)
    # tau_ext of the contact balances what the joints push with (tau - g + tau_ext = 0) ...
    assert np.linalg.norm(tau_ext + pushed) < 0.05 * np.linalg.norm(pushed)
    # ... and maps back to the contact force at the tip, f_ext = J^{T+} tau_ext ~ (0, 0, F) in W
    np.testing.assert_allclose((pinv_jt @ tau_ext)[:3], rot @ ft[:3], atol=0.05 * force)
    assert (pinv_jt @ tau_ext)[2] == pytest.approx(force, rel=0.05)


def test_ft_reads_the_peg_pressing_on_the_block_top(make_world):
    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.0, 0.0))  # the nominal, untilted bore
    mouth, _ = world.hole_pose()
    ft, _, _ = _press(world, mouth + [0.025, 0.0, 0.0], 15.0)            # on the ring, 25 mm off the axis
    assert ft[2] == pytest.approx(-15.0, rel=0.05)
    truth = world.truth()
    assert truth["in_contact"] and abs(truth["insertion_depth_m"]) < 5e-4


def _jacobian_at_operator_point(world, q):
    return sensors.point_jacobian(world.cid, world.robot, OPERATOR_LINK, q.tolist(), world.operator_point())


def test_operator_wrench_shows_in_tau_ext_not_in_ft(make_world):
    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.0, 0.0))  # the nominal, untilted bore
    wrench = np.array([10.0, -5.0, 8.0, 0.5, -0.3, 0.4])
    world.apply_operator_wrench(wrench)
    world.step(world.gravity_torque())
    q, _, tau_ext = world.joint_state()
    expected = _jacobian_at_operator_point(world, q).T @ wrench
    np.testing.assert_allclose(tau_ext, expected, atol=0.05 * np.abs(expected).max())
    assert not world.ft_wrench().any()


def test_operator_wrench_acts_where_documented(make_world):
    """Cancelling J^T w at link 7's COM holds the arm still: the force and moment act there, in W."""
    wrench = np.array([12.0, 6.0, -9.0, 0.6, -0.8, 0.5])
    drifts = []
    for cancel in (True, False):
        world = make_world()
        world.reset("empty", seed=0)
        x0, _ = world.tcp_pose()
        world.apply_operator_wrench(wrench)
        for _ in range(300):
            q, _, _ = world.joint_state()
            tau = world.gravity_torque(q)
            if cancel:
                tau = tau - _jacobian_at_operator_point(world, q).T @ wrench
            world.step(tau)
        drifts.append(np.linalg.norm(world.tcp_pose()[0] - x0))
    assert drifts[0] < 2e-4 < 5e-3 < drifts[1]


def test_operator_wrench_duration_and_clear(make_world):
    world = make_world()
    world.reset("empty", seed=0)
    world.apply_operator_wrench([0, 0, 10.0, 0, 0, 0], duration_steps=3)
    seen = []
    for _ in range(5):
        world.step(world.gravity_torque())
        seen.append(bool(world.joint_state()[2].any()))
    assert seen == [True, True, True, False, False]
    world.apply_operator_wrench([0, 0, 10.0, 0, 0, 0])
    world.step(world.gravity_torque())
    world.apply_operator_wrench(np.zeros(6))
    world.step(world.gravity_torque())
    assert not world.joint_state()[2].any()
    with pytest.raises(ValueError):
        world.apply_operator_wrench([0.0, np.nan, 0, 0, 0, 0])
    assert p.isConnected(world.cid)


def test_ft_and_tau_ext_are_the_sum_over_the_contact_points(make_world):
    """The vectorised sensing equals the per-point sum (reference formula) with the peg in the bore."""
    from sim_helpers import drive_down

    world = make_world()
    world.reset("peg_in_hole", seed=0, hole_offset=(0.0, 0.0))  # the nominal, untilted bore
    mouth, _ = world.hole_pose()
    drive_down(world, mouth[:2], depth_below_mouth=0.035, steps=1500, ramp=1000, ff=(5.0, 0.0, 0.0))
    cid, robot, tool = world.cid, world.robot, world.tool_link
    cps = p.getContactPoints(bodyA=robot, physicsClientId=cid)
    assert len({c[2] for c in cps}) >= 2                      # the bottom and at least one wall
    origin, orn = p.getLinkState(robot, tool, computeForwardKinematics=True, physicsClientId=cid)[4:6]
    force, moment = np.zeros(3), np.zeros(3)
    for c in cps:
        assert c[1] == robot and c[3] == tool
        f = c[9] * np.array(c[7]) + c[10] * np.array(c[11]) + c[12] * np.array(c[13])
        force += f
        moment += np.cross(np.array(c[5]) - origin, f)
    rot = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    np.testing.assert_allclose(world.ft_wrench(), np.concatenate((rot.T @ force, rot.T @ moment)),
                               rtol=1e-9, atol=1e-9)
    q = world.joint_state()[0]
    tau_ref = sensors.jacobian(cid, robot, tool, q.tolist()).T @ np.concatenate((force, moment))
    np.testing.assert_allclose(world.joint_state()[2], tau_ref, rtol=1e-9, atol=1e-9)
    assert len(world.tool_contacts()) == len(cps)
