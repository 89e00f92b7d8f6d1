"""The controller in lockstep with the real simulator (services/sim/world.py), in process and without the bus:
each step the controller answers the sim's state of that step (joint state, F/T reading in the sensor frame,
as the nodes exchange them) and the sim applies the torque for one period."""

import numpy as np
import pinocchio as pin
import pytest

from services.controller.controller import QPController
from services.sim.world import SimWorld

IK_ONLY = np.tile([1.0, 0.0, 0.0], (6, 1))


@pytest.fixture
def world(cfg):
    w = SimWorld(cfg)
    w.reset("empty", 0)
    yield w
    w.close()


def test_1000_random_targets_in_lockstep_never_exceed_limits(cfg, world):
    """1000 random targets (up to 0.5 m and 1.2 rad away, many out of reach; 20 ms each, one in twenty
    held 0.3-0.5 s so the arm runs into its limits), mixed task weights: at every sample the joint positions
    stay inside the URDF limits, the velocities and accelerations the commanded torque produces stay
    within dq_max and ddq_max, and the commanded torque never exceeds tau_max.

    The sim adds a viscous joint friction -c dq (sim.physics.joint_damping) that the controller does not
    model: the realized acceleration is the commanded one minus B^-1 c dq (up to ~10 % of ddq_max at the
    wrist at full speed), so that term is added back before comparing velocities and accelerations.
    Positions are the sim's own: a joint braking at full deceleration toward its bound loses a few % of
    it to that friction (coupled through B^-1) and Bullet integrates q+ = q + dt dq+ (the Del Prete
    bounds assume q + dt dq + dt^2/2 qdd), so it stops a little past the controller's bound (q_margin
    inside the URDF limit; up to 2 mrad in the runs tried): that is what q_margin is for, hence half of it."""
    ctl = QPController(cfg)
    ctl.blender.beta = 0.0  # agents "answered" already
    rc, dt = cfg.robot, cfg.clock.dt
    c_f = cfg.sim.physics.joint_damping
    q_min, q_max = ctl.model.q_min, ctl.model.q_max
    margin = cfg.controller.q_margin
    dq_max, ddq_max, tau_max = (np.asarray(v, dtype=float) for v in (rc.dq_max, rc.ddq_max, rc.tau_max))
    q, dq, tau_ext = world.joint_state()
    ctl.model.update(q, np.zeros(7))
    p0, R0 = ctl.model.p.copy(), ctl.model.R.copy()
    rng = np.random.default_rng(7)
    worst = np.full(5, -np.inf)  # excess over: URDF q, q with margin, dq, ddq, tau
    nearest, fastest = np.inf, 0.0
    steps = fallbacks = limited = 0
    for _ in range(1000):
        R = pin.exp3(rng.uniform(-1.2, 1.2, 3)) @ R0
        x_d = (p0 + rng.uniform(-0.5, 0.5, 3), pin.Quaternion(R).coeffs().copy())
        w = rng.dirichlet(np.ones(3), size=6) if rng.random() < 0.3 else IK_ONLY
        f_d = rng.uniform(0.0, 5.0, 6)
        for _ in range(int(rng.integers(300, 500)) if rng.random() < 0.05 else 20):
            r = ctl.step(q, dq, tau_ext, world.ft_wrench(), x_d, w, f_d, f_env_in_sensor=True)
            fallbacks += r.fallback
            limited += not ctl.joint_limit.fast_path
            friction = np.linalg.solve(ctl.model.B, c_f * dq)  # B^-1 c dq (model at q, updated by the step)
            world.step(r.tau)
            q1, dq1, tau_ext = world.joint_state()
            ddq = (dq1 - dq) / dt + friction  # the acceleration of the commanded torque alone
            dq_cmd = dq + dt * ddq
            worst = np.maximum(worst, [max((q_min - q1).max(), (q1 - q_max).max()),
                                       max((q_min + margin - q1).max(), (q1 - q_max + margin).max()),
                                       (np.abs(dq_cmd) - dq_max).max(), (np.abs(ddq) - ddq_max).max(),
                                       (np.abs(r.tau) - tau_max).max()])
            nearest = min(nearest, (q1 - q_min).min(), (q_max - q1).min())
            fastest = max(fastest, (np.abs(dq1) / dq_max).max())
            steps += 1
            q, dq = q1, dq1
    assert fallbacks == 0
    assert worst[0] < 0.0, worst  # inside the robot's position limits
    assert worst[1] < 0.5 * margin, worst  # beyond the controller's bound, within its margin
    assert (worst[2:] <= 1e-6).all(), worst
    # the limits were exercised, not only respected: the arm came to the margin and to full speed
    assert nearest < margin + 0.01 and fastest > 0.95 and limited > 0.05 * steps, (nearest, fastest, limited)
