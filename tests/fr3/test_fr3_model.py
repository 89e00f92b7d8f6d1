"""Pinocchio on the repository's FR3 URDF against libfranka's own model (``load_model()``) of the
arm franka-sim serves, over the configurations of a real motion; the flange and tool frames pinned.

libfranka's model is the one the robot gives: the mass matrix, the Coriolis torque and the zero
Jacobian of the end-effector frame, which with ``F_T_EE`` the identity is the flange (``link8``).
franka-sim serves the same URDF to libfranka, so the two must agree to rounding: the tolerance is
1e-9 relative to each quantity's largest entry (the largest difference seen is ~4e-16).

The state's ``O_T_EE`` is another matter: franka-sim computes it from its MuJoCo model, at link 7,
0.107 m short of the flange, and Menagerie's kinematics differ from franka_description's by
~0.1 mm and ~6e-4 rad: pinned to link 7 within 1 mm and 2e-3 rad. The tool centre point is the
flange plus the F/T sensor and the tool of the ``robot`` section."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pylibfranka
import pytest
from fr3_helpers import FRANKA_ADDRESS

from services.common.config import load_config
from services.common.robot_description import TCP_LINK, tool_geometry, urdf_path
from services.common.robots.fr3_description import (
    FLANGE_OFFSET_Z,
    FR3_FLANGE,
    FR3_LINK7,
    FR3_URDF,
    franka_config,
)
from services.controller.franka.contract import CommandContract

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
RELATIVE_TOLERANCE = 1e-9
SAMPLES_EVERY = 20  # cycles: ~150 configurations over 3 s
STIFFNESS = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])  # libfranka's joint impedance example
DAMPING = np.array([50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0])


def _column_major(values, rows: int, cols: int) -> np.ndarray:
    return np.array(values).reshape(cols, rows).T


def _sweep(seconds: float = 3.0):
    """Drive the arm along slow sinusoids of every joint (joint impedance, within the FCI's torque
    rate limit); returns libfranka's (q, dq, M, coriolis, J_EE, O_T_EE) every SAMPLES_EVERY cycles."""
    cfg = franka_config(load_config())
    robot = pylibfranka.Robot(FRANKA_ADDRESS, pylibfranka.RealtimeConfig.kIgnore)
    model = robot.load_model()
    fc = cfg.franka
    contract = CommandContract(fc.tau_max, fc.tau_rate_max, fc.tau_rate_share, cfg.clock.dt,
                               np.full(7, -10.0), np.full(7, 10.0), 0.0, fc.dq_max, 1.0)
    rng = np.random.default_rng(7)
    amplitude, omega = rng.uniform(0.15, 0.35, 7), rng.uniform(1.0, 2.5, 7)
    phase = rng.uniform(0, 2 * np.pi, 7)
    control = robot.start_torque_control()
    samples, q0 = [], None
    for k in range(int(seconds / cfg.clock.dt)):
        state, _ = control.readOnce()
        q, dq = np.array(state.q), np.array(state.dq)
        if q0 is None:
            q0 = q.copy()
        t = k * cfg.clock.dt
        q_ref = q0 + amplitude * np.sin(omega * t + phase) - amplitude * np.sin(phase)
        dq_ref = amplitude * omega * np.cos(omega * t + phase)
        tau = STIFFNESS * (q_ref - q) + DAMPING * (dq_ref - dq) + np.array(model.coriolis(state))
        command = pylibfranka.Torques(contract.command(tau).tolist())
        if k % SAMPLES_EVERY == 0 and k > 0:
            samples.append((q, dq, _column_major(model.mass(state), 7, 7), np.array(model.coriolis(state)),
                            _column_major(model.zero_jacobian(state), 6, 7),
                            _column_major(state.O_T_EE, 4, 4)))
        control.writeOnce(command)
    for _ in range(200):  # stop: the command back to zero within the rate limit
        control.readOnce()
        tau, done = contract.stopping()
        command = pylibfranka.Torques(tau.tolist())
        command.motion_finished = done
        control.writeOnce(command)
        if done:
            break
    return samples


@pytest.fixture(scope="module")
def sweep(franka_sim):
    return _sweep()


def _close(ours: np.ndarray, theirs: np.ndarray) -> float:
    return float(np.abs(ours - theirs).max() / max(np.abs(theirs).max(), 1e-12))


def test_the_arm_moved_through_many_configurations(sweep):
    qs = np.array([s[0] for s in sweep])
    assert len(sweep) >= 100
    assert (qs.max(axis=0) - qs.min(axis=0)).min() > 0.1  # every joint swept over > 0.1 rad
    assert np.abs(np.array([s[1] for s in sweep])).max() > 0.2  # with speed: Coriolis is not zero


def test_mass_matrix_coriolis_and_zero_jacobian_equal_libfranka(sweep):
    model = pin.buildModelFromUrdf(str(FR3_URDF))
    data = model.createData()
    flange = model.getFrameId(FR3_FLANGE)
    worst = {"mass": 0.0, "coriolis": 0.0, "jacobian": 0.0}
    for q, dq, M, coriolis, J, _ in sweep:
        pin.crba(model, data, q)
        B = np.triu(data.M) + np.triu(data.M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, dq) @ dq
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J_pin = pin.getFrameJacobian(model, data, flange, LWA)
        worst["mass"] = max(worst["mass"], _close(B, M))
        worst["coriolis"] = max(worst["coriolis"], _close(C, coriolis))
        worst["jacobian"] = max(worst["jacobian"], _close(J_pin, J))
    assert max(worst.values()) < RELATIVE_TOLERANCE, worst


def test_flange_and_tool_frames_are_pinned(sweep):
    """franka-sim's O_T_EE is link 7 (its MuJoCo model's); the flange is 0.107 m along link 7's z; the
    tcp is the flange plus the sensor and the tool, with the flange's axes."""
    cfg = franka_config(load_config())
    model = pin.buildModelFromUrdf(urdf_path(cfg.robot))
    data = model.createData()
    q, *_, O_T_EE = sweep[len(sweep) // 2]
    pin.framesForwardKinematics(model, data, q)
    link7, flange = data.oMf[model.getFrameId(FR3_LINK7)], data.oMf[model.getFrameId(FR3_FLANGE)]
    tcp = data.oMf[model.getFrameId(TCP_LINK)]
    served = pin.SE3(O_T_EE)
    assert np.linalg.norm(served.translation - link7.translation) < 1e-3
    assert np.linalg.norm(pin.log3(served.rotation @ link7.rotation.T)) < 2e-3
    np.testing.assert_allclose((link7.inverse() * flange).translation, [0.0, 0.0, FLANGE_OFFSET_Z],
                               atol=1e-12)
    np.testing.assert_allclose((link7.inverse() * flange).rotation, np.eye(3), atol=1e-12)
    length = cfg.robot.sensor_length + tool_geometry(cfg.robot)[1]
    np.testing.assert_allclose((flange.inverse() * tcp).translation, [0.0, 0.0, length], atol=1e-12)
    np.testing.assert_allclose((flange.inverse() * tcp).rotation, np.eye(3), atol=1e-12)
