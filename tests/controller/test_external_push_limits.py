"""An operator who pushes hard ("the robot never exceeds its joint limits ... or a bounded
end-effector speed"): the joint-limit layer bounds the robot's *actual* acceleration, the external
torque's included, and holds the tool tip below ``robot.tcp_speed_max`` even when the admittance alone
would let a push of F drive it at F / C_d. Pinocchio plant, 1 kHz, the push as tau_ext = J^T F."""

import numpy as np
import pinocchio as pin
import pytest
from controller_plant import PinPlant, run, target_of, tcp_pose

from services.controller.controller import QPController

AC_ONLY = np.tile([0.0, 1.0, 0.0], (6, 1))


def _controller(cfg):
    ctl = QPController(cfg)
    ctl.blender.beta = 0.0  # agents "answered" already: no safe ramp at the start
    return ctl


def _tip_speed(ctl, plant) -> float:
    J = pin.computeFrameJacobian(plant.model, plant.data, plant.q, ctl.model.tcp_id, pin.LOCAL_WORLD_ALIGNED)
    return float(np.linalg.norm(J[:3] @ plant.dq))


def test_a_strong_push_in_admittance_stays_below_the_tool_speed_bound(cfg):
    """40 N along y in AC: eq. 17 alone would reach 40 / C_d = 1 m/s; the tool tip stays at or below
    tcp_speed_max, close to the controller's share of it (it follows the hand, it does not stop)."""
    ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    F = np.array([0.0, 40.0, 0.0, 0.0, 0.0, 0.0])
    assert F[1] / cfg.controller.cd_lin > 1.5 * cfg.robot.tcp_speed_max
    p0, R0 = tcp_pose(ctl, plant.q)
    speeds = run(ctl, plant, 500, target_of(p0, R0), AC_ONLY, force_W=F,
                 record=lambda r, pl: (_tip_speed(ctl, pl), r.fallback, r.speed_limited))
    v = np.array([s for s, _, _ in speeds])
    assert not any(fb for _, fb, _ in speeds)
    assert v.max() <= cfg.robot.tcp_speed_max, v.max()
    assert v[-100:].min() > 0.8 * cfg.controller.tcp_speed_share * cfg.robot.tcp_speed_max, v[-100:].min()
    assert any(lim for _, _, lim in speeds)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pushes_toward_the_joint_limits_never_break_them(cfg, seed):
    """Hard pushes (20-35 N as the shipped operator scenarios: the wrist motors cannot resist much more;
    0.3-1.2 s each, random directions) in AC and blends: the robot's joint positions, velocities and
    accelerations (what it really does, the push included), its torques and its tool-tip speed stay within
    their limits at every sample."""
    ctl = _controller(cfg)
    rc = cfg.robot
    plant = PinPlant(rc, rc.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    rng = np.random.default_rng(seed)
    # to the tolerance of the layer's QP (PIQP, eps 1e-7): 1 urad, 0.01 % of the rates
    q_lo = ctl.model.q_min + cfg.controller.q_margin - 1e-6
    q_hi = ctl.model.q_max - cfg.controller.q_margin + 1e-6
    dq_max, ddq_max, tau_max = (np.asarray(v) * (1 + 1e-4) for v in (rc.dq_max, rc.ddq_max, rc.tau_max))
    worst = np.full(5, -np.inf)
    for _ in range(12):
        direction = rng.normal(size=3)
        F = np.concatenate((rng.uniform(20.0, 35.0) * direction / np.linalg.norm(direction), np.zeros(3)))
        w = AC_ONLY if rng.random() < 0.6 else rng.dirichlet([1.0, 4.0, 1.0], size=6)
        rec = run(ctl, plant, int(rng.uniform(300, 1200)), target_of(p0, R0), w, force_W=F,
                  record=lambda r, pl: (pl.q, pl.dq, pl.ddq, r.tau, _tip_speed(ctl, pl)))
        for q, dq, ddq, tau, v in rec:
            worst = np.maximum(worst, [max((q_lo - q).max(), (q - q_hi).max()), (np.abs(dq) - dq_max).max(),
                                       (np.abs(ddq) - ddq_max).max(), (np.abs(tau) - tau_max).max(),
                                       v - rc.tcp_speed_max])
    assert (worst <= 0.0).all(), dict(zip(("q", "dq", "ddq", "tau", "tip speed"), worst, strict=True))
