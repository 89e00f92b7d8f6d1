"""A Pinocchio forward-dynamics plant for the controller's closed-loop tests (no simulator, no bus)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from services.agents import law
from services.controller.model import RobotModel, build_model


class PinPlant:
    """q'' = aba(q, dq, tau + tau_ext); the step integrates exactly for a constant q'' over dt (the
    discretization the Del Prete bounds assume)."""

    def __init__(self, robot_cfg, q0, dt=0.001):
        self.model = build_model(robot_cfg)
        self.data = self.model.createData()
        self.q = np.array(q0, dtype=float)
        self.dq = np.zeros(self.model.nv)
        self.ddq = np.zeros(self.model.nv)
        self.dt = dt

    def step(self, tau, tau_ext=None):
        tau_total = tau if tau_ext is None else tau + tau_ext
        self.ddq = pin.aba(self.model, self.data, self.q, self.dq, tau_total)
        dt = self.dt
        self.q = self.q + dt * self.dq + 0.5 * dt * dt * self.ddq
        self.dq = self.dq + dt * self.ddq
        return self.q, self.dq


def tcp_pose(ctl, q):
    """(p, R) of the tcp at q, with the controller's model (updated to q, zero velocity)."""
    ctl.model.update(q, np.zeros(len(q)))
    return ctl.model.p.copy(), ctl.model.R.copy()


def target_of(p, R):
    """x_d in the controller's input format (pos3, quat_xyzw4)."""
    return p, pin.Quaternion(R).coeffs().copy()


def run(ctl, plant, steps, x_d, weights_L, f_d_L=None, force_W=None, record=None):
    """Closed loop: controller -> plant for ``steps`` periods. ``force_W`` (6, at the tcp, W axes) is
    applied to the plant as tau_ext = J^T F and measured by the controller's joint-torque pipeline."""
    f_d_L = np.zeros(6) if f_d_L is None else f_d_L
    zeros6 = np.zeros(6)
    out = []
    for _ in range(steps):
        tau_ext = np.zeros(plant.model.nv)
        if force_W is not None:
            J = pin.computeFrameJacobian(plant.model, plant.data, plant.q, ctl.model.tcp_id,
                                         pin.LOCAL_WORLD_ALIGNED)
            tau_ext = J.T @ force_W
        r = ctl.step(plant.q, plant.dq, tau_ext, zeros6, x_d, weights_L, f_d_L)
        plant.step(r.tau, tau_ext)
        if record is not None:
            out.append(record(r, plant))
    return out


class HeldToolPlant(PinPlant):
    """A :class:`PinPlant` whose tool is held still by a rigid fixture (a peg wedged in its bore): the
    fixture's wrench on the tool is the one that keeps J qdd + Jdot dq = 0; the F/T sensor reads it
    (``f_env``, W axes at the tcp) and the joint torque sensors its J^T f_env (``tau_ext``). Only the
    nullspace of J can move."""

    def __init__(self, robot_cfg, q0, tcp_id, dt=0.001):
        super().__init__(robot_cfg, q0, dt)
        self.tcp_id = tcp_id
        self.f_env = np.zeros(6)
        self.tau_ext = np.zeros(self.model.nv)

    def step(self, tau, tau_ext=None):
        m, d, frame = self.model, self.data, pin.LOCAL_WORLD_ALIGNED
        free = pin.aba(m, d, self.q, self.dq, tau)
        J = pin.computeFrameJacobian(m, d, self.q, self.tcp_id, frame)
        pin.forwardKinematics(m, d, self.q, self.dq, 0 * self.dq)
        jdqd = pin.getFrameClassicalAcceleration(m, d, self.tcp_id, frame).vector
        B = pin.crba(m, d, self.q)
        B = np.triu(B) + np.triu(B, 1).T
        BinvJT = np.linalg.solve(B, J.T)
        self.f_env = -np.linalg.solve(J @ BinvJT, J @ free + jdqd)  # stops the tool
        self.tau_ext = J.T @ self.f_env
        return super().step(tau, self.tau_ext)


def law_weights(cfg, rng, n=6):
    """Weights as the agents send them: eq. 29e's softmax of integrators within ±σ_w/2."""
    half = cfg.agents.sigma_w / 2
    return law.weights(rng.uniform(-half, half, (n, 3)))


def start_pose(cfg):
    """(p, R) of the tcp at the ready pose."""
    model = RobotModel(cfg.robot, cfg.controller.lambda_damping)
    model.update(np.array(cfg.robot.q_ready), np.zeros(model.nv))
    return model.p.copy(), model.R.copy()


def closed_loop(cfg, rng, controllers, steps=600):
    """The same inputs to each controller at every step of a closed loop: a Pinocchio plant driven by
    the first one's torque from the ready pose, a target 6 cm away, an operator's push from step 200,
    a sensed contact every other 100 steps, the law's weights and f_d changing every 10 steps.
    Yields (step, the controllers' results)."""
    plant = PinPlant(cfg.robot, np.array(cfg.robot.q_ready))
    p, R = start_pose(cfg)
    x_d = target_of(p + np.array([0.05, -0.03, 0.02]), R)
    for k in range(steps):
        if k % 10 == 0:
            w, fd = law_weights(cfg, rng), rng.uniform(0.0, 15.0, 6)
        push = np.zeros(7) if k < 200 else 2.0 * np.sin(np.arange(7) + k / 50)
        f_env = np.zeros(6) if (k // 100) % 2 == 0 else np.array([0.0, 0.0, -8.0, 0.1, 0.0, 0.0])
        results = [ctl.step(plant.q, plant.dq, push, f_env, x_d, w, fd) for ctl in controllers]
        yield k, results
        plant.step(results[0].tau, push)
