"""The controller's Pinocchio model against PyBullet on the same generated URDF, and its own identities."""

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from services.common.robot_description import urdf_path
from services.controller.model import RobotModel, pose_error, sensor_wrench_to_world


@pytest.fixture(scope="module")
def bullet(cfg):
    cid = p.connect(p.DIRECT)
    p.setGravity(0, 0, -9.81, physicsClientId=cid)
    body = p.loadURDF(urdf_path(cfg.robot), useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                      physicsClientId=cid)
    yield cid, body
    p.disconnect(cid)


def _random_q(model, rng):
    lo, hi = model.q_min + 0.1, model.q_max - 0.1
    return lo + (hi - lo) * rng.random(model.nv)


def test_mass_matrix_and_gravity_match_pybullet(cfg, bullet, rng):
    cid, body = bullet
    m = RobotModel(cfg.robot)
    movable = [j for j in range(p.getNumJoints(body, physicsClientId=cid))
               if p.getJointInfo(body, j, physicsClientId=cid)[2] != p.JOINT_FIXED]
    assert len(movable) == 7
    for _ in range(5):
        q = _random_q(m, rng)
        m.update(q, np.zeros(7))
        B_pb = np.array(p.calculateMassMatrix(body, q.tolist(), physicsClientId=cid))
        g_pb = np.array(p.calculateInverseDynamics(body, q.tolist(), [0.0] * 7, [0.0] * 7,
                                                   physicsClientId=cid))
        np.testing.assert_allclose(m.B, B_pb, atol=1e-6, rtol=1e-5)
        np.testing.assert_allclose(m.gravity(), g_pb, atol=1e-6, rtol=1e-5)
        np.testing.assert_allclose(m.nle, g_pb, atol=1e-9)  # dq = 0: h = 0


def test_tcp_frame_matches_pybullet(cfg, bullet, rng):
    cid, body = bullet
    m = RobotModel(cfg.robot)
    names = {p.getJointInfo(body, j, physicsClientId=cid)[12].decode(): j
             for j in range(p.getNumJoints(body, physicsClientId=cid))}
    q = _random_q(m, rng)
    for j, qj in zip([0, 1, 2, 3, 4, 5, 6], q, strict=True):
        p.resetJointState(body, j, qj, physicsClientId=cid)
    m.update(q, np.zeros(7))
    state = p.getLinkState(body, names["tcp"], computeForwardKinematics=True, physicsClientId=cid)
    np.testing.assert_allclose(m.p, state[4], atol=1e-6)
    R_pb = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
    np.testing.assert_allclose(m.R, R_pb, atol=1e-6)


def test_model_identities(cfg, rng):
    m = RobotModel(cfg.robot, cfg.controller.lambda_damping)
    q = _random_q(m, rng)
    dq = rng.uniform(-1, 1, 7)
    m.update(q, dq)
    np.testing.assert_allclose(m.B, m.B.T, atol=1e-12)
    np.testing.assert_allclose(m.Binv @ m.B, np.eye(7), atol=1e-9)
    # Jdot dq by finite differences along the motion
    eps = 1e-7
    m2 = RobotModel(cfg.robot)
    m2.update(q + eps * dq, dq)
    np.testing.assert_allclose((m2.J - m.J) @ dq / eps, m.Jdqd, atol=1e-5)
    np.testing.assert_allclose(m.xdot, m.J @ dq)
    # dynamically consistent pseudo-inverse: J^{T+} J^T = I, and f_ext = J^{T+} J^T F = F
    np.testing.assert_allclose(m.JTpinv @ m.J.T, np.eye(6), atol=1e-5)


def test_pose_error_uses_world_rotation_log(rng):
    R = pin.utils.rpyToMatrix(*rng.uniform(-1, 1, 3))
    w = np.array([0.1, -0.2, 0.3])
    R_d = pin.exp3(w) @ R  # rotate by w about the world axes
    e = pose_error(np.ones(3), R_d, np.zeros(3), R)
    np.testing.assert_allclose(e[:3], 1.0)
    np.testing.assert_allclose(e[3:], w, atol=1e-12)


def test_sensor_wrench_to_world_moves_moment_to_tcp():
    R = pin.utils.rpyToMatrix(0.0, 0.0, np.pi / 2)
    f_S = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    w = sensor_wrench_to_world(f_S, R, np.zeros(3), np.array([0.0, 0.0, 0.1]))
    np.testing.assert_allclose(w[:3], [0.0, 1.0, 0.0], atol=1e-12)
    # moment at the tcp of a force applied at the sensor origin: (p_S - p_tcp) x f
    np.testing.assert_allclose(w[3:], np.cross([0, 0, -0.1], [0, 1, 0]), atol=1e-12)
