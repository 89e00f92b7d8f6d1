"""The compiled controller step (``controller.backend: compiled``, the default): the step of
:class:`~services.controller.controller.QPController` (its fused backend) in C++, on Pinocchio's and
PIQP's C++ headers, bound with nanobind (``native/``, module ``a3cqp_step``; built by
``deploy/install.sh``). The same inputs, outputs and state; the Python step stays the reference
(``tests/controller/test_compiled_step.py`` holds the two together within 1e-9).

What the compiled step does not take: limits added at run time (``QPController.add_limit``) and
the task lists of the ``python`` backend; both are the Python step's.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from services.common.robot_description import TCP_LINK, TOOL_LINK, urdf_path
from services.controller.controller import require_fused_tasks
from services.controller.step_result import StepResult
from services.controller.weights import activation_level

try:
    import a3cqp_step
except ImportError as exc:  # pragma: no cover - the install builds it
    a3cqp_step = None
    _IMPORT_ERROR = exc


def _array(values) -> np.ndarray:
    return np.asarray(values, dtype=float)


def step_params(cfg):
    """The compiled step's parameters from the configuration (the same values QPController reads)."""
    c, rc = cfg.controller, cfg.robot
    p = a3cqp_step.StepParams()
    p.urdf_path, p.tcp_frame, p.tool_frame = str(urdf_path(rc)), TCP_LINK, TOOL_LINK
    p.armature = _array(rc.armature)
    p.dt, p.lambda_damping = float(cfg.clock.dt), c.lambda_damping
    p.tau_max, p.dq_max, p.ddq_max = _array(rc.tau_max), _array(rc.dq_max), _array(rc.ddq_max)
    p.fallback_damping = _array(c.fallback_damping)
    p.q_posture = _array(c.q_posture if len(c.q_posture) else rc.q_ready)
    p.q_margin = c.q_margin
    p.kp, p.ktheta, p.kq, p.epsilon, p.posture_weight = c.kp, c.ktheta, c.kq, c.epsilon, c.posture_weight
    p.tikhonov_qdd, p.off_level, p.safe_blend_tau = c.tikhonov_qdd, activation_level(cfg), c.safe_blend_tau
    p.cp, p.cv, p.qstar_max_dev = c.cp, c.cv, c.qstar_max_dev
    p.lambda_d_lin, p.lambda_d_rot, p.cd_lin, p.cd_rot = c.lambda_d_lin, c.lambda_d_rot, c.cd_lin, c.cd_rot
    p.ac_consistent = c.ac_form == "consistent"
    p.f_max, p.friction_cone, p.mu = _array(c.f_max), c.friction_cone, c.mu
    fc = a3cqp_step.ContactForceParams()
    fc.contact_force, fc.default_sign = c.contact_force, _array(c.fd_default_sign)
    fc.friction_aware, fc.mu = c.fc_friction_aware, c.mu
    fc.ki_dt = c.fc_ki * float(cfg.clock.dt)
    fc.damping = _array([c.fc_damping_lin] * 3 + [c.fc_damping_rot] * 3)
    fc.press_walls, fc.ki_max_speed = c.fc_press_walls, c.fc_ki_max_speed
    fc.guard_speed, fc.guard_damping = c.fc_guard_speed, c.fc_guard_damping
    p.fc = fc
    p.tcp_speed_limit, p.tcp_brake_acc = c.tcp_speed_share * rc.tcp_speed_max, c.tcp_brake_acc
    p.power_tol = c.power_tol
    p.qp_max_iter, p.qp_active_set_iter = c.qp_max_iter, c.qp_active_set_iter
    p.qp_eps_abs, p.qp_eps_rel = c.qp_eps_abs, c.qp_eps_rel
    return p


class CompiledModel:
    """What the nodes read of the controller's model after a step: q, the tcp pose (p, R, oMf),
    g(q), the joint limits (views into the compiled step: copy what you keep)."""

    def __init__(self, core):
        self._core = core
        self.nv = 7
        self.q_min, self.q_max = core.q_min.copy(), core.q_max.copy()
        self.q, self.p, self.R = core.q, core.p, core.R

    @property
    def oMf(self) -> pin.SE3:
        """The tcp pose in W at the last step."""
        return pin.SE3(self.R.copy(), self.p.copy())

    def gravity(self) -> np.ndarray:
        """g(q) of eq. 4 at the last step."""
        return self._core.gravity.copy()


class CompiledController:
    """:class:`~services.controller.controller.QPController`'s interface on the compiled step:
    ``step(q, dq, tau_ext, f_env, x_d, weights_L, f_d_L, fresh, f_env_in_sensor)`` returns the same
    :class:`~services.controller.step_result.StepResult`, ``reset()`` forgets the same state."""

    def __init__(self, cfg):
        if a3cqp_step is None:
            raise RuntimeError(f"controller.backend 'compiled': the compiled step does not import "
                               f"({_IMPORT_ERROR}); run deploy/install.sh, or set controller.backend: fused")
        self.cfg = cfg.controller
        require_fused_tasks(self.cfg)
        self.core = core = a3cqp_step.Controller(step_params(cfg))
        self.model = CompiledModel(core)
        self._views = (core.tau, core.qdd_star, core.f_star, core.e_x_L, core.f_env_L, core.f_ope_L,
                       core.xdot_L, core.weights_L, core.f_d_L, core.weights_W_diag, core.f_ctc)
        self._last_xd = self._last_w = self._last_fd = None
        self._zero6 = np.zeros(6)
        self._status_names: dict = {}

    @property
    def fallbacks(self) -> int:
        return self.core.fallbacks

    @property
    def power_violations(self) -> int:
        return self.core.power_violations

    def add_limit(self, limit) -> None:
        raise NotImplementedError("the compiled step has its limits built in; a limit added at run time "
                                  "needs the Python step (controller.backend: fused)")

    def reset(self) -> None:
        """Forget the integrated references, the target and the blend (counters are kept)."""
        self.core.reset()
        self._last_xd = None

    def step(self, q, dq, tau_ext, f_env, x_d, weights_L=None, f_d_L=None, fresh: bool = True,
             f_env_in_sensor: bool = False) -> StepResult:
        """One control period: :meth:`QPController.step
        <services.controller.controller.QPController.step>` (the same arguments, the same result)."""
        t0 = time.perf_counter_ns()
        core = self.core
        if x_d is not None and x_d is not self._last_xd:  # inputs are treated as immutable
            core.set_target(np.asarray(x_d[0], dtype=float), np.asarray(x_d[1], dtype=float))
        self._last_xd = x_d
        agent = weights_L is not None
        if agent and (weights_L is not self._last_w or f_d_L is not self._last_fd):  # a new agent output
            self._last_w, self._last_fd = weights_L, f_d_L
            core.set_agent_output(np.asarray(weights_L, dtype=float).reshape(6, 3),
                                  self._zero6 if f_d_L is None else np.asarray(f_d_L, dtype=float))
        core.step(np.asarray(q, dtype=float), np.asarray(dq, dtype=float), np.asarray(tau_ext, dtype=float),
                  np.asarray(f_env, dtype=float), agent, bool(fresh), bool(f_env_in_sensor))
        (tau, qdd_star, f_star, e_x_L, f_env_L, f_ope_L, xdot_L, w_L, fd_L, w_diag, f_ctc) = (
            v.copy() for v in self._views)
        power, us_a, us_b, safe_share, st_a, st_b, fallback, sat, clipped, slow = core.flags
        names = self._status_names
        sa = names.get(st_a) or names.setdefault(st_a, a3cqp_step.status_name(st_a))
        sb = names.get(st_b) or names.setdefault(st_b, a3cqp_step.status_name(st_b))
        return StepResult(
            tau=tau, qdd_star=qdd_star, f_star=f_star, e_x_L=e_x_L, f_env_L=f_env_L, f_ope_L=f_ope_L,
            xdot_L=xdot_L, weights_L=w_L, f_d_L=fd_L, weights_W_diag=w_diag, f_ctc=f_ctc,
            power=power, power_violations=core.power_violations, solve_us_a=us_a, solve_us_b=us_b,
            step_us=(time.perf_counter_ns() - t0) * 1e-3, status_a=sa, status_b=sb,
            fallback=fallback, fallbacks=core.fallbacks, safe_share=safe_share,
            dominant=np.array(core.dominant), torque_saturated=sat, accel_clipped=clipped,
            speed_limited=slow)
