"""The point mass of eq. 35 as a plain numpy Gymnasium environment (no torch), for peers like SB3.

:class:`PointMassNumpyEnv` is one environment of :class:`training.pointmass.PointMassBatch` written
for one environment at a time: the same law (eq. 26-30 of :mod:`services.agents.law`: integrators,
softmax, the controller's task activation, reward), the same ``substeps`` of the per-axis loop at
``clock.dt`` (semi-implicit Euler), the same segments drawn from the same scenario seed
(:func:`draw_scenario`), the same observation (``obs_mode`` "law", "axis" or "paper") and the same episode
length (``truncated`` at the horizon, never ``terminated``).  The state is kept in Python floats
(one environment: no arrays to vectorize over), with the operations in the order of the batched
version, so that ``reset(seed=S)`` followed by the same actions gives the trajectory of a batch's
environment of scenario seed ``S`` (to rounding, tested in ``tests/training/test_numpy_env.py``).

``reset()`` without a seed draws the next scenario seed from the environment's ``np_random`` (seeded
by the last ``reset(seed=...)``), as Gymnasium environments do.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from services.agents import law
from services.controller.weights import activation_level
from training.scenario import (
    CONTACT,
    CONTACT_OPERATOR,
    FREE,
    N_UNIFORMS,
    OPERATOR,
    check_segment_mix,
    draw_scenario,
    fc_direction,
    segment_type,
)


def _lerp(u: float, lo_hi) -> float:
    lo, hi = lo_hi
    return lo + (hi - lo) * u


class PointMassNumpyEnv(gym.Env):
    """One point mass of eq. 35 with the adaptation law; ``step(action)`` is one 100 Hz agent step.

    ``cfg``: a loaded configuration (None: :func:`services.common.config.load_config`).  Observation:
    the actor features of ``obs_mode`` (float64, all in [0, 1]); action: the law's rates in [-1, 1]⁴
    (clipped); reward: eq. 30; info of ``reset``: ``scenario_seed``.
    """

    metadata = {"render_modes": []}

    def __init__(self, cfg=None, obs_mode: str = "law"):
        if cfg is None:
            from services.common.config import load_config
            cfg = load_config()
        if obs_mode not in law.OBS_MODES:
            raise ValueError(f"obs mode {obs_mode!r} is not one of {sorted(law.OBS_MODES)}")
        self.cfg, self.obs_mode = cfg, obs_mode
        self.tc = tc = cfg.training
        check_segment_mix(tc)
        self.p = p = law.law_params(cfg, "x")
        c = cfg.controller
        self.dt, self.substeps = cfg.clock.dt, cfg.clock.agent_decimation
        self.mass, self.kp, self.kv = tc.mass, c.kp, 2.0 * float(np.sqrt(c.kp))
        self.ratio, self.c_d, self.c_f = tc.mass / c.lambda_d_lin, c.cd_lin, c.fc_damping_lin
        self.contact_force, self.press_walls = c.contact_force, bool(c.fc_press_walls)
        level = activation_level(cfg)
        self.off = level * (1.0 + 1e-9) if level else None   # as weights.task_activation applies it
        self.seg_len = max(1, round(tc.episode_s / tc.segments / p.dt))
        self.horizon = self.seg_len * tc.segments
        f = law.OBS_MODES[obs_mode]
        self.observation_space = gym.spaces.Box(0.0, 1.0, (f,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float64)
        self.scenario_seed = None

    # ------------------------------------------------------------------ scenario
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        s = int(seed) if seed is not None else int(self.np_random.integers(2**62))
        self.scenario_seed = s
        tc, p = self.tc, self.p
        u = draw_scenario(s, tc.segments)
        press, latch = fc_direction(u, tc, self.press_walls)
        self.press, self.latch = float(press), bool(latch)
        self.kind = self.press
        self.u = u.tolist()
        self.x = self.v = self.xd = 0.0
        if tc.random_init:
            half = p.sigma_w / 2
            self.wb = [-half + 2 * half * self.u[i] for i in range(3)]
            self.fd = p.fd_max * self.u[3]
        else:
            self.wb = [float(w) for w in p.w_breve0]
            self.fd = float(p.fd0)
        self.t = 0
        self.xw, self.kw = 1.0, 1.0
        self.hand_on = False
        self.hand_x0 = self.hand_d = self.hand_k = self.hand_t0 = self.hand_end = 0.0
        self._begin_segment(0)
        self._sense(0.0)
        return self._obs(), {"scenario_seed": s}

    def _begin_segment(self, k: int) -> None:
        tc, x = self.tc, self.x
        u0, u1, u2, u3, u4, u5 = self.u[4 + k * N_UNIFORMS: 4 + (k + 1) * N_UNIFORMS]
        typ = int(segment_type(u0, tc.p_free, tc.p_contact, tc.p_contact_operator))
        retreat = typ == FREE and x > self.xw           # pressing on the wall: it stays, x_d is off it
        if retreat:
            self.xd = x - _lerp(u1, tc.retreat_jump)
        elif typ == FREE:
            self.xd = x + tc.free_jump * (2 * u1 - 1)
            self.xw = self.xd + _lerp(u2, tc.free_wall)
        elif typ in (CONTACT, CONTACT_OPERATOR):
            self.xw = x + _lerp(u1, tc.contact_wall)
            self.xd = self.xw + _lerp(u3, tc.contact_depth)
        else:
            self.xw = x + 1.0
        if not retreat:
            self.kw = _lerp(u3 if typ == FREE else u4, tc.wall_k)
        self.hand_on = typ in (OPERATOR, CONTACT_OPERATOR)
        self.hand_x0 = x
        self.hand_k = _lerp(u3, tc.hand_k)
        if typ == CONTACT_OPERATOR:
            self.hand_d = -_lerp(u5, tc.hand_d)                          # off the wall
            self.hand_t0 = round(_lerp(u2, tc.grab_s) / self.p.dt) * self.p.dt    # on an agent step
            self.hand_end = self.hand_t0 + _lerp(u4, tc.grab_hold)
        else:
            self.hand_d = (-1.0 if u5 < 0.5 else 1.0) * _lerp(u1, tc.hand_d)
            self.hand_t0 = 0.0
            self.hand_end = _lerp(u4, tc.hand_hold)
        self.seg_type = typ
        self.seg_t0 = self.t

    def _forces(self, x: float, v: float, tau: float) -> tuple[float, float]:
        """Contact and operator forces at time ``tau`` [s] into the segment."""
        tc = self.tc
        pen = x - self.xw
        f_env = -self.kw * pen - tc.wall_c * v if pen > 0 else 0.0
        held = tau - self.hand_t0                    # [s] since the hand grabbed (< 0: not yet)
        if not self.hand_on or held < 0:
            return f_env, 0.0
        ramp = min(1.0, held / tc.hand_ramp_s)
        vh = (1.0 / tc.hand_ramp_s) if held < tc.hand_ramp_s else 0.0
        xh = self.hand_x0 + self.hand_d * ramp
        return f_env, self.hand_k * (xh - x) + tc.hand_c * (self.hand_d * vh - v)

    def _sense(self, tau: float) -> None:
        """The forces at ``tau`` and eq. 26 from them."""
        p = self.p
        f_env, f_ope = self._forces(self.x, self.v, tau)
        self.s = (min(max(abs(self.xd - self.x) / p.e_max, 0.0), 1.0),
                  min(max(abs(f_env) / p.f_env_max, 0.0), 1.0),
                  min(max(abs(f_ope) / p.f_ope_max, 0.0), 1.0))

    # ------------------------------------------------------------------ law and dynamics
    def _softmax(self) -> tuple[float, float, float]:
        """eq. 29e, in the order of :func:`services.agents.law.weights`."""
        b0, b1, b2 = self.wb
        top = max(b0, b1, b2)
        z0, z1, z2 = math.exp(b0 - top), math.exp(b1 - top), math.exp(b2 - top)
        tot = z0 + z1 + z2
        return z0 / tot, z1 / tot, z2 / tot

    def _fd_normalized(self) -> float:
        return self.fd / self.p.fd_max if self.p.fd_max > 0 else 0.0

    def _obs(self) -> np.ndarray:
        if self.obs_mode == "paper":
            return np.array(self.s)
        if self.obs_mode == "axis":
            return np.array((*self.s, self.kind))
        return np.array((*self.s, *self._softmax(), self._fd_normalized()))

    def step(self, action):
        p = self.p
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0).tolist()
        half, rate = p.sigma_w / 2.0, p.sigma_w * p.dt
        self.wb = [min(max(b + rate * ai, -half), half) for b, ai in zip(self.wb, a[:3], strict=True)]
        self.fd = min(max(self.fd + p.sigma_f * p.dt * a[3], 0.0), p.fd_max)
        w1, w2, w3 = self._softmax()
        if self.off is not None:                         # weights.task_activation
            w1, w2, w3 = (max(w1 - self.off, 0.0), max(w2 - self.off, 0.0), max(w3 - self.off, 0.0))
            tot = w1 + w2 + w3
            w1, w2, w3 = w1 / tot, w2 / tot, w3 / tot
        m, kp, kv, ratio, c_d, c_f, dt = self.mass, self.kp, self.kv, self.ratio, self.c_d, self.c_f, self.dt
        xd, fd, x, v = self.xd, self.fd, self.x, self.v
        tau0 = (self.t - self.seg_t0) * p.dt
        w3s = w3 * self.press                            # FC's direction s (1.0: w3's own bits)
        for j in range(self.substeps):
            f_env, f_ope = self._forces(x, v, tau0 + j * dt)
            if self.latch and -f_env > self.contact_force:   # a sensed contact sets s
                self.press, self.latch, w3s = 1.0, False, w3
            f_ext = f_env + f_ope
            u = (w1 * m * (kp * (xd - x) - kv * v) + w2 * (ratio - 1.0) * f_ext
                 - w2 * ratio * c_d * v + w3s * (fd - c_f * v))
            v = v + dt * (f_ext + u) / m
            x = x + dt * v
        self.x, self.v = x, v
        self.t += 1
        tau = (self.t - self.seg_t0) * p.dt
        if self.hand_on and self.hand_t0 == tau:         # the hand takes the tool where it is
            self.hand_x0 = self.x
        if self.hand_on and tau >= self.hand_end:        # release: x_d := the taught position
            self.xd, self.hand_on = self.x, False
        self._sense(tau)
        a1, a2, a3, a4 = p.alpha
        s = self.s
        r = -a1 * s[0] - a2 * s[2] + a3 * s[1] - a4 * self._fd_normalized()
        done = self.t >= self.horizon
        if not done and self.t % self.seg_len == 0:
            self._begin_segment(self.t // self.seg_len)
            self._sense(0.0)
        return self._obs(), float(r), False, bool(done), {}
