"""Closed loop on a Pinocchio forward-dynamics plant (pin.aba) at 1 kHz: the behaviours of section III."""

import numpy as np
import pinocchio as pin
import pytest
from controller_plant import HeldToolPlant, PinPlant, run, target_of, tcp_pose

from services.common.config import load_config
from services.controller.controller import QPController

IK_ONLY = np.tile([1.0, 0.0, 0.0], (6, 1))
AC_ONLY = np.tile([0.0, 1.0, 0.0], (6, 1))
STEP_KP = 100.0


def _controller(cfg, **over):
    if over:
        cfg = load_config(overrides={"controller": over})
    ctl = QPController(cfg)
    ctl.blender.beta = 0.0  # agents "answered" already: no safe ramp at the start
    return cfg, ctl


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_ik_step_is_critically_damped(cfg, axis):
    """A 5 cm step: eq. 15 with f_ext = 0 is xdd + 2 w xd + w^2 (x - x_d) = 0, w = sqrt(k_p).
    At k_p = 100: eq. 15 holds while the response stays inside the arm's limits, and a raw 5 cm step
    at the service gain (900: 45 m/s^2 at once) saturates the torques; the jobs never send raw steps."""
    cfg, ctl = _controller(cfg, kp=STEP_KP)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    step = np.zeros(3)
    step[axis] = 0.05
    x_d = target_of(p0 + step, R0)
    T = 1.2
    xs = np.array(run(ctl, plant, int(T / 0.001), x_d, IK_ONLY,
                      record=lambda r, pl: tcp_pose(ctl, pl.q)[0]))
    x = (xs[:, axis] - p0[axis]) / 0.05
    t = 0.001 * np.arange(1, len(x) + 1)
    w = np.sqrt(cfg.controller.kp)
    analytic = 1.0 - (1.0 + w * t) * np.exp(-w * t)
    overshoot = x.max() - 1.0
    assert overshoot < 0.02
    settle = t[np.nonzero(np.abs(x - 1.0) > 0.02)[0][-1]]
    t_s = 5.8335 / w  # (1 + w t) e^{-w t} = 0.02
    assert abs(settle - t_s) < 0.1 * t_s, (settle, t_s)
    assert np.abs(x - analytic).max() < 0.05
    # the other axes stay put
    others = [i for i in range(3) if i != axis]
    assert np.abs(xs[:, others] - p0[others]).max() < 2e-3


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_ik_rotation_step_is_critically_damped(cfg, axis):
    """A 0.1 rad rotation step about each world axis: the rotational part of eq. 15 on the rotation error
    log3(R_d R^T) (a fixed axis u: phi'' + 2 w phi' + w^2 (phi - theta) = 0, w = sqrt(k_theta))."""
    cfg, ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    theta, u = 0.1, np.eye(3)[axis]
    x_d = target_of(p0, pin.exp3(theta * u) @ R0)
    T = 1.2
    poses = run(ctl, plant, int(T / 0.001), x_d, IK_ONLY, record=lambda r, pl: tcp_pose(ctl, pl.q))
    phi = np.array([pin.log3(R @ R0.T) for _, R in poses])  # rotation vector from the start pose, W
    x = phi[:, axis] / theta
    t = 0.001 * np.arange(1, len(x) + 1)
    w = np.sqrt(cfg.controller.ktheta)
    analytic = 1.0 - (1.0 + w * t) * np.exp(-w * t)
    assert x.max() - 1.0 < 0.02  # overshoot
    settle = t[np.nonzero(np.abs(x - 1.0) > 0.02)[0][-1]]
    t_s = 5.8335 / w  # (1 + w t) e^{-w t} = 0.02
    assert abs(settle - t_s) < 0.1 * t_s, (settle, t_s)
    assert np.abs(x - analytic).max() < 0.05
    # the other rotation axes and the position stay put
    others = [i for i in range(3) if i != axis]
    assert np.abs(phi[:, others]).max() < 0.02 * theta
    assert np.abs(np.array([p for p, _ in poses]) - p0).max() < 2e-3


def test_ac_constant_force_gives_velocity_f_over_cd(cfg):
    """AC only: eq. 17, Lambda_d xdd + C_d xd = F  ->  xd -> F / C_d."""
    cfg, ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    F = np.array([0.0, 8.0, 0.0, 0.0, 0.0, 0.0])
    p0, R0 = tcp_pose(ctl, plant.q)
    rec = run(ctl, plant, 800, target_of(p0, R0), AC_ONLY, force_W=F,
              record=lambda r, pl: (ctl.model.xdot.copy(), r.f_ope_L.copy(), r.fallback))
    v = np.array([a for a, _, _ in rec])
    v_ss = F[1] / cfg.controller.cd_lin
    assert not any(fb for _, _, fb in rec)
    late = v[600:, 1]  # > 4 time constants Lambda_d / C_d
    assert np.abs(late / v_ss - 1.0).max() < 0.05, (late.min(), late.max(), v_ss)
    assert np.abs(v[600:, [0, 2]]).max() < 0.05 * v_ss
    # f_ope = f_ext - f_env sees the whole force (f_env = 0 here), in L
    _, R = tcp_pose(ctl, plant.q)
    np.testing.assert_allclose(R @ rec[-1][1][:3], F[:3], atol=0.05)


def _same_pose_other_elbow(ctl, q_ready, delta=0.4):
    """A configuration with the tcp pose of q_ready but the elbow moved along the nullspace."""
    model, data = ctl.model.model, ctl.model.data
    p_ref, R_ref = tcp_pose(ctl, q_ready)
    q = q_ready.copy()
    for _ in range(40):
        J = pin.computeFrameJacobian(model, data, q, ctl.model.tcp_id, pin.LOCAL_WORLD_ALIGNED)
        null = np.linalg.svd(J)[2][-1]
        q = q + (delta / 40) * null * np.sign(null[2] + 1e-12)
        for _ in range(5):  # project back onto the pose
            p, R = tcp_pose(ctl, q)
            e = np.concatenate((p_ref - p, pin.log3(R_ref @ R.T)))
            J = pin.computeFrameJacobian(model, data, q, ctl.model.tcp_id, pin.LOCAL_WORLD_ALIGNED)
            q = q + np.linalg.pinv(J) @ e
    return q


def test_nullspace_elbow_converges_to_posture_with_ee_held(cfg):
    cfg, ctl = _controller(cfg)
    q_d = np.array(cfg.robot.q_ready)
    q0 = _same_pose_other_elbow(ctl, q_d)
    assert np.abs(q0 - q_d).max() > 0.2
    plant = PinPlant(cfg.robot, q0)
    p0, R0 = tcp_pose(ctl, q0)
    rec = run(ctl, plant, 3000, target_of(p0, R0), IK_ONLY,
              record=lambda r, pl: np.abs(r.e_x_L).max())
    assert max(rec) < 2e-3  # the end effector holds its pose (< 2 mm / 2 mrad)
    assert np.abs(plant.q - q_d).max() < 0.02, plant.q - q_d


def test_random_targets_never_exceed_limits(cfg):
    """200 random targets (50 ms each, up to 0.4 m and 0.8 rad away, some out of reach): joint positions,
    velocities, accelerations and torques stay within their limits at every sample."""
    cfg, ctl = _controller(cfg)
    rc = cfg.robot
    plant = PinPlant(rc, rc.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    rng = np.random.default_rng(1)
    q_lo = ctl.model.q_min + cfg.controller.q_margin - 1e-9
    q_hi = ctl.model.q_max - cfg.controller.q_margin + 1e-9
    dq_max, ddq_max, tau_max = (np.asarray(v) + 1e-6 for v in (rc.dq_max, rc.ddq_max, rc.tau_max))
    worst = np.zeros(4)
    fallbacks = 0
    for _ in range(200):
        p = p0 + rng.uniform(-0.4, 0.4, 3)
        R = pin.exp3(rng.uniform(-0.8, 0.8, 3)) @ R0
        w = rng.dirichlet(np.ones(3), size=6) if rng.random() < 0.3 else IK_ONLY
        rec = run(ctl, plant, 50, target_of(p, R), w, rng.uniform(0, 5, 6),
                  record=lambda r, pl: (pl.q, pl.dq, pl.ddq, r.tau, r.fallback))
        for q, dq, ddq, tau, fb in rec:
            fallbacks += fb
            worst = np.maximum(worst, [max((q_lo - q).max(), (q - q_hi).max()), (np.abs(dq) - dq_max).max(),
                                       (np.abs(ddq) - ddq_max).max(), (np.abs(tau) - tau_max).max()])
    assert fallbacks == 0
    assert (worst <= 0.0).all(), worst


def test_fc_presses_a_table_with_f_d(cfg):
    """FC on the local tool axis (IK elsewhere) against a spring-damper table under the tool (the plant's
    contact, k = 5000 N/m, c = 100 N s/m): the sensed reaction converges to f_d, pressing against it."""
    cfg, ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    assert R0[:, 2] @ [0, 0, -1] > 0.99  # the tool points down in the ready pose
    z_table, k, c, f_d = p0[2], 5000.0, 100.0, 10.0
    w = IK_ONLY.copy()
    w[2] = [0.0, 0.0, 1.0]
    fd = np.zeros(6)
    fd[2] = f_d
    x_d = target_of(p0, R0)
    model, data = plant.model, plant.data
    forces = []
    for _ in range(2000):
        J = pin.computeFrameJacobian(model, data, plant.q, ctl.model.tcp_id, pin.LOCAL_WORLD_ALIGNED)
        z = pin.updateFramePlacement(model, data, ctl.model.tcp_id).translation[2]
        vz = (J @ plant.dq)[2]
        f_env = np.zeros(6)
        if z < z_table:
            f_env[2] = max(0.0, k * (z_table - z) - c * vz)  # the table pushes up (W +z)
        tau_ext = J.T @ f_env
        r = ctl.step(plant.q, plant.dq, tau_ext, f_env, x_d, w, fd)
        plant.step(r.tau, tau_ext)
        forces.append(f_env[2])
    assert not r.fallback
    assert ctl.fc.sign[2] == 1.0  # presses along the tool axis, against the reaction (f_env^L_z < 0)
    late = np.array(forces[-500:])
    assert np.abs(late / f_d - 1.0).max() < 0.05, (late.min(), late.max())
    assert r.power <= cfg.controller.power_tol  # Theorem 4: the contact force does no positive work at rest


@pytest.mark.parametrize("posture_weight", [None, 1e-4])
def test_a_held_tool_does_not_swing_the_elbow_under_an_unreachable_target(cfg, posture_weight):
    """The tool held by a fixture (a peg wedged in its bore) and a target 5 cm away that IK cannot reach
    (45 m/s^2 asked of it, beyond the joints' acceleration bounds): the fixture's reaction cancels what
    is meant for the tool, and the nullspace moves by the posture term alone. Weighted 1e-4, the
    posture term lost to the bounds: QP 24a bought the unreachable acceleration through the nullspace
    and the elbow swung through its whole range at the joints' speed limits."""
    over = {} if posture_weight is None else {"posture_weight": posture_weight}
    cfg, ctl = _controller(cfg, **over)
    plant = HeldToolPlant(cfg.robot, cfg.robot.q_ready, ctl.model.tcp_id)
    p0, R0 = tcp_pose(ctl, plant.q)
    x_d = target_of(p0 + np.array([0.03, -0.03, 0.03]), R0)
    zeros6, dq_max = np.zeros(6), np.asarray(cfg.robot.dq_max)
    swing = speed = 0.0
    for _ in range(2000):
        r = ctl.step(plant.q, plant.dq, plant.tau_ext, plant.f_env, x_d, IK_ONLY, zeros6)
        plant.step(r.tau)
        swing = max(swing, float(np.abs(plant.q - cfg.robot.q_ready).max()))
        speed = max(speed, float(np.max(np.abs(plant.dq) / dq_max)))
    held = posture_weight is None
    assert (swing < 0.02 and speed < 0.02) == held, (swing, speed)
