"""The training point mass (eq. 35, training.pointmass) responds like one local axis of the deployed
controller (QP 24 + eq. 4 on the Pinocchio plant of tests/controller/controller_plant.py): the same law
weights (the softmax of w̆ at the integrator bounds, and a blend) and the same force give the same
velocity, displacement or contact force within 20 %.

The controller's axis is the tool's local x (robot.q_ready: world (0.707, -0.707, 0)), where the
Panda's Cartesian mass 1 / (J B^-1 J^T)_xx = 3.32 kg is near training.mass (3.6 kg, the harmonic mean
over the three axes), and the tool's local z pressing a spring table for the force cases (FC's axis in
the peg task); the other axes keep IK.

Not in the point mass (nor in the paper's eq. 35 and its stability proof): eq. 5's feedback toward the
reference of eq. 6-7. q* integrates the IK acceleration, which stays nonzero while e_x does, so under a
sustained push on an IK axis eq. 5 acts as an integral term and the deployed IK yields less than the
per-axis loop says (half at 6 N, or nothing once the integral has caught up, depending on the
reference's clamp and re-anchoring). The IK case therefore compares the point mass with the controller
without eq. 5 (c_p = c_v = 0: the per-axis loop itself) and only bounds the deployed one: never softer
than the point mass."""

import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "controller"))
from controller_plant import PinPlant, run, target_of, tcp_pose  # noqa: E402

from services.agents import law  # noqa: E402
from services.common.config import load_config  # noqa: E402
from services.controller.controller import QPController  # noqa: E402
from training.pointmass import DTYPE, PointMassBatch  # noqa: E402

torch.set_num_threads(1)

HALF = 3.0                          # σ_w / 2: the law's integrator bound
W_BREVE = {"IK": (HALF, -HALF, -HALF), "AC": (-HALF, HALF, -HALF), "FC": (-HALF, -HALF, HALF),
           "IK+AC": (HALF, HALF, -HALF), "IK+FC": (HALF, -HALF, HALF)}   # blends: (0.5, 0.5, 0) ...
PUSH = 6.0                          # [N] constant push
F_D = 10.0                          # [N] FC's f_d
K_WALL, C_WALL = 5000.0, 100.0      # the spring table / wall
REL = 0.20


@pytest.fixture(scope="module")
def cfg():
    return load_config()


# ---------------------------------------------------------------- the point mass (training code)
def _pointmass(cfg, w_breve, fd=0.0, xw=1.0, push=0.0, press=1.0):
    """One PointMassBatch held in a hand-made situation: w̆ and f_d fixed (zero action keeps them),
    x_d = x = 0, a wall at ``xw`` (k = K_WALL, c = training.wall_c) and an optional constant push;
    ``press`` 1: an axis FC presses along (the tool's z), 0: one where it holds zero force."""
    pm = PointMassBatch(cfg, 1)
    pm.reset([0])
    pm.seg_len = pm.horizon = 10**9                  # never a new segment
    pm.x = torch.zeros(1, dtype=DTYPE)
    pm.v = torch.zeros(1, dtype=DTYPE)
    pm.xd = torch.zeros(1, dtype=DTYPE)
    pm.xw = torch.tensor([xw], dtype=DTYPE)
    pm.kw = torch.tensor([K_WALL], dtype=DTYPE)
    pm.hand_on = torch.zeros(1, dtype=torch.bool)
    pm.w_breve = torch.tensor([w_breve], dtype=DTYPE)
    pm.fd = torch.tensor([fd], dtype=DTYPE)
    pm.push = torch.tensor([push], dtype=DTYPE)
    pm.press = torch.tensor([press], dtype=DTYPE)
    return pm


def _pm_run(pm, seconds):
    """Agent steps with a zero action for ``seconds``; (x, v, f_env) at the end."""
    hold = torch.zeros(1, 4, dtype=DTYPE)
    for _ in range(round(seconds / pm.p.dt)):
        pm.step(hold)
    return float(pm.x[0]), float(pm.v[0]), float(pm.f_env[0])


# ---------------------------------------------------------------- the deployed controller
def _controller(cfg, **over):
    if over:
        cfg = load_config(overrides={"controller": over})
    ctl = QPController(cfg)
    ctl.blender.beta = 0.0          # the agents answered already: no safe ramp at the start
    return ctl


def _table(axis, w_breve):
    """The law's weights (softmax of ``w_breve``) on local ``axis``, the law's IK on the others."""
    w = np.tile(law.weights(np.array(W_BREVE["IK"])), (6, 1))
    w[axis] = law.weights(np.array(w_breve))
    return w


def _ctl_push(cfg, w_breve, seconds, fd_x: float = 0.0, **over):
    """A constant push along the tool's local x (f_d = ``fd_x`` on it): (displacement, velocity)
    along it at the end."""
    ctl = _controller(cfg, **over)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    u = R0[:, 0]
    F = np.concatenate((PUSH * u, np.zeros(3)))
    fd = np.zeros(6)
    fd[0] = fd_x
    rec = run(ctl, plant, round(seconds / cfg.clock.dt), target_of(p0, R0), _table(0, w_breve), f_d_L=fd,
              force_W=F, record=lambda r, pl: (r.fallback, ctl.model.p @ u, ctl.model.xdot[:3] @ u))
    assert not any(fb for fb, *_ in rec)
    return rec[-1][1] - p0 @ u, rec[-1][2]


def _ctl_press(cfg, w_breve, seconds):
    """The tool's local z (world -z) on a spring-damper table 2 mm up (x_d = the start, 2 mm into
    it); f_d = F_D on that axis: the table's reaction at the end."""
    ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    z_table = p0[2] + 0.002
    w = _table(2, w_breve)
    fd = np.zeros(6)
    fd[2] = F_D
    x_d = target_of(p0, R0)
    model, data = plant.model, plant.data
    f_env = np.zeros(6)
    for _ in range(round(seconds / cfg.clock.dt)):
        J = pin.computeFrameJacobian(model, data, plant.q, ctl.model.tcp_id, pin.LOCAL_WORLD_ALIGNED)
        z = pin.updateFramePlacement(model, data, ctl.model.tcp_id).translation[2]
        f_env = np.zeros(6)
        if z < z_table:
            f_env[2] = max(0.0, K_WALL * (z_table - z) - C_WALL * (J @ plant.dq)[2])
        tau_ext = J.T @ f_env
        r = ctl.step(plant.q, plant.dq, tau_ext, f_env, x_d, w, fd)
        assert not r.fallback
        plant.step(r.tau, tau_ext)
    return f_env[2]


def _close(pm, ctl, what):
    print(f"{what}: point mass {pm:.4g}, controller {ctl:.4g} ({100 * (pm / ctl - 1):+.1f} %)")
    assert pm == pytest.approx(ctl, rel=REL), what


# ---------------------------------------------------------------- the cases
def test_ac_under_a_constant_push_follows_at_f_over_cd(cfg):
    x_pm, v_pm, _ = _pm_run(_pointmass(cfg, W_BREVE["AC"], push=PUSH), 1.0)
    d_ctl, v_ctl = _ctl_push(cfg, W_BREVE["AC"], 1.0)
    v_ss = PUSH / cfg.controller.cd_lin
    _close(v_pm, v_ctl, "AC push: velocity at 1 s [m/s]")
    _close(x_pm, d_ctl, "AC push: displacement over 1 s [m]")
    assert v_pm == pytest.approx(v_ss, rel=0.02) and v_ctl == pytest.approx(v_ss, rel=0.05)


def test_ik_under_a_constant_push_holds_with_its_spring(cfg):
    x_pm, v_pm, _ = _pm_run(_pointmass(cfg, W_BREVE["IK"], push=PUSH), 1.0)
    d_ctl, v_ctl = _ctl_push(cfg, W_BREVE["IK"], 1.0, cp=0.0, cv=0.0)
    _close(x_pm, d_ctl, "IK push (controller without eq. 5): static displacement [m]")
    assert x_pm == pytest.approx(PUSH / (cfg.training.mass * cfg.controller.kp), rel=0.01)
    assert abs(v_pm) < 1e-4 and abs(v_ctl) < 1e-3
    d_dep, v_dep = _ctl_push(cfg, W_BREVE["IK"], 1.0)
    print(f"IK push (deployed, with eq. 5): {d_dep:.4g} m (point mass {x_pm:.4g} m)")
    assert abs(d_dep) <= (1 + REL) * x_pm and abs(v_dep) < 1e-3


def test_a_half_ik_half_ac_blend_yields_between(cfg):
    """w = (0.5, 0.5, 0) (w̆ = (3, 3, -3)): static e = F (1/Λ + 1/Λ_d) / K_p on both."""
    x_pm, _, _ = _pm_run(_pointmass(cfg, W_BREVE["IK+AC"], push=PUSH), 1.5)
    d_ctl, _ = _ctl_push(cfg, W_BREVE["IK+AC"], 1.5)
    _close(x_pm, d_ctl, "(0.5, 0.5, 0) push: static displacement [m]")
    c = cfg.controller
    assert x_pm == pytest.approx(PUSH * (1 / cfg.training.mass + 1 / c.lambda_d_lin) / c.kp, rel=0.01)


def test_fc_along_a_non_pressing_axis_lets_the_tool_drift_undamped(cfg):
    """FC on the tool's local x (``fd_default_sign`` 0 there): the controller holds zero force, with
    no damping, and a push accelerates the tool as the point mass's other axis kind
    (``training.p_pressing_axis``); f_d asks for 10 N and nothing of it shows."""
    seconds = 0.15
    x_pm, v_pm, _ = _pm_run(_pointmass(cfg, W_BREVE["FC"], fd=F_D, push=PUSH, press=0.0), seconds)
    d_ctl, v_ctl = _ctl_push(cfg, W_BREVE["FC"], seconds, fd_x=F_D)
    _close(v_pm, v_ctl, "FC on a non-pressing axis, pushed: velocity [m/s]")
    _close(x_pm, d_ctl, "FC on a non-pressing axis, pushed: displacement [m]")
    free = PUSH / cfg.training.mass
    assert v_pm == pytest.approx(free * seconds, rel=0.02)     # undamped: F t / Λ


def test_fc_against_a_spring_wall_presses_with_fd(cfg):
    _, _, f_pm = _pm_run(_pointmass(cfg, W_BREVE["FC"], fd=F_D, xw=-0.002), 2.0)
    f_ctl = _ctl_press(cfg, W_BREVE["FC"], 2.0)
    _close(-f_pm, f_ctl, "FC on a wall: contact force [N]")
    assert -f_pm == pytest.approx(F_D, rel=0.01)


def test_a_half_ik_half_fc_blend_presses_between(cfg):
    """w = (0.5, 0, 0.5), x_d 2 mm into the wall: 0.5 f_d plus half the IK spring's push."""
    _, _, f_pm = _pm_run(_pointmass(cfg, W_BREVE["IK+FC"], fd=F_D, xw=-0.002), 2.0)
    f_ctl = _ctl_press(cfg, W_BREVE["IK+FC"], 2.0)
    _close(-f_pm, f_ctl, "(0.5, 0, 0.5) on a wall: contact force [N]")
