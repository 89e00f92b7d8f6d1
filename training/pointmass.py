"""The 1-DoF point mass of eq. 35 with its scenarios, batched in torch (no loop per environment).

It is one local axis of the deployed controller (QP 24 with eq. 4; the per-axis closed loop in the
docstring of :mod:`services.controller.stacked_tasks`), with the controller's own gains:

``Λ ẍ = f_ext + w1 Λ (K_p e_x - K_v ẋ) + w2 (Λ/Λ_d - 1) f_ext - w2 (Λ/Λ_d) C_d ẋ + w3 (f_d - c_f ẋ)``,

``K_p`` = ``controller.kp``, ``K_v = 2 √K_p`` (eq. 10-11), ``Λ_d`` = ``controller.lambda_d_lin``,
``C_d`` = ``controller.cd_lin`` (eq. 17), ``c_f`` = ``controller.fc_damping_lin`` (FC's damping),
``Λ`` = ``training.mass`` (the Panda's translational
Cartesian mass), ``w`` = the law's softmax (eq. 29e) through
:func:`services.controller.weights.task_activation` at ``controller.task_off_share`` (as the
controller applies it), ``f_ext = f_env + f_ope``, ``ẍ_pd = 0``.  Eq. 35 as printed is this loop with
``C_d ẋ`` for ``(Λ/Λ_d) C_d ẋ`` (equal when ``Λ = Λ_d``).  Physics at ``clock.dt`` (1 kHz,
semi-implicit Euler), ``clock.agent_decimation`` sub-steps per agent step (100 Hz) with the weights
held.

Geometry: the only wall is on the +x side; ``f_env = -k (x - x_w) - c ẋ`` while penetrated (the
reaction pushes back, ≤ 0) and ``f_d`` presses towards +x, against the sensed reaction (the sign
convention of :mod:`services.agents.law`).  The operator is a hand spring-damper
``f_ope = k_h (x_h - x) + c_h (ẋ_h - ẋ)`` whose position ramps ``d`` away from the grab point.

Scenarios: an episode is ``segments`` segments; at the start of each, the type
is drawn (free / contact / operator) and set up from the *current* state:
- free: ``x_d`` jumps by ±``free_jump``; the wall moves to ``free_wall`` beyond ``x_d``;
- contact: the wall is ``contact_wall`` ahead, ``x_d`` is ``contact_depth`` behind it;
- operator: no wall (1 m away); the hand pulls ``hand_d`` (either way) for ``hand_hold`` s and lets
  go; on release ``x_d`` becomes the taught position (the current ``x``).
All random numbers of an episode are drawn at reset from the environment's own scenario seed, so
that any environment of a batch can be replayed alone (the scalar wrapper) bit for bit.
"""

from __future__ import annotations

import numpy as np
import torch

from services.agents import law
from services.controller.weights import activation_level, task_activation
from training.scenario import CONTACT, FREE, N_UNIFORMS, OPERATOR, draw_scenario

DTYPE = torch.float64   # the environment and the law on it run in float64

CRITIC_EXTRA = 9        # privileged critic inputs beyond the actor's "law" features


class PointMassBatch:
    """N point masses with the adaptation law; ``step(action)`` is one 100 Hz agent step."""

    def __init__(self, cfg, n: int, obs_mode: str = "law"):
        self.cfg, self.n, self.obs_mode = cfg, int(n), obs_mode
        self.tc = cfg.training
        self.p = law.law_params(cfg, "x")
        self.dt = cfg.clock.dt
        c = cfg.controller              # the deployed controller's gains: one source of truth
        self.kp, self.kv = c.kp, 2.0 * float(np.sqrt(c.kp))
        self.lambda_d, self.c_d = c.lambda_d_lin, c.cd_lin
        self.c_f = c.fc_damping_lin
        self.off_level = activation_level(cfg) or None  # the controller's task_activation level
        self.substeps = cfg.clock.agent_decimation
        self.seg_len = max(1, round(self.tc.episode_s / self.tc.segments / self.p.dt))
        self.horizon = self.seg_len * self.tc.segments
        z = torch.zeros(self.n, dtype=DTYPE)
        self.x, self.v, self.xd, self.fd = z.clone(), z.clone(), z.clone(), z.clone()
        self.w_breve = torch.zeros(self.n, 3, dtype=DTYPE)
        self.t = 0
        self.seeds = [0] * self.n
        self.u = torch.zeros(self.n, 4 + self.tc.segments * N_UNIFORMS, dtype=DTYPE)

    # ------------------------------------------------------------------ scenario
    @staticmethod
    def _lerp(u, lo_hi):
        lo, hi = lo_hi
        return lo + (hi - lo) * u

    def reset(self, seeds) -> None:
        """Start a new episode in every environment, env ``i`` from scenario seed ``seeds[i]``."""
        seeds = [int(s) for s in seeds]
        if len(seeds) != self.n:
            raise ValueError(f"need {self.n} seeds, got {len(seeds)}")
        self.seeds = seeds
        self.u = torch.as_tensor(np.stack([draw_scenario(s, self.tc.segments) for s in seeds]),
                                 dtype=DTYPE)
        z = torch.zeros(self.n, dtype=DTYPE)
        self.x, self.v, self.xd = z.clone(), z.clone(), z.clone()
        half = self.p.sigma_w / 2
        if self.tc.random_init:
            self.w_breve = -half + 2 * half * self.u[:, 0:3]
            self.fd = self.p.fd_max * self.u[:, 3]
        else:
            self.w_breve = torch.as_tensor(self.p.w_breve0, dtype=DTYPE).expand(self.n, 3).clone()
            self.fd = torch.full((self.n,), self.p.fd0, dtype=DTYPE)
        self.t = 0
        self.xw = torch.full((self.n,), 1.0, dtype=DTYPE)
        self.kw = torch.full((self.n,), 1.0, dtype=DTYPE)
        self.seg_type = torch.zeros(self.n, dtype=torch.long)
        self.hand_on = torch.zeros(self.n, dtype=torch.bool)
        self.hand_x0, self.hand_d = z.clone(), z.clone()
        self.hand_k, self.hand_end = z.clone(), z.clone()
        self._begin_segment(0)
        self.f_env, self.f_ope = self._forces(self.x, self.v, 0.0)
        self.s = law.normalize(self.xd - self.x, self.f_env, self.f_ope, self.p)

    def _begin_segment(self, k: int) -> None:
        tc = self.tc
        u = self.u[:, 4 + k * N_UNIFORMS: 4 + (k + 1) * N_UNIFORMS]
        typ = torch.where(u[:, 0] < tc.p_free, FREE,
                          torch.where(u[:, 0] < tc.p_free + tc.p_contact, CONTACT, OPERATOR))
        free, ctc, ope = typ == FREE, typ == CONTACT, typ == OPERATOR
        xd_free = self.x + tc.free_jump * (2 * u[:, 1] - 1)
        xw_ctc = self.x + self._lerp(u[:, 1], tc.contact_wall)
        self.xd = torch.where(free, xd_free, torch.where(ctc, xw_ctc + self._lerp(u[:, 3], tc.contact_depth),
                                                         self.xd))
        self.xw = torch.where(free, xd_free + self._lerp(u[:, 2], tc.free_wall),
                              torch.where(ctc, xw_ctc, self.x + 1.0))
        self.kw = self._lerp(torch.where(free, u[:, 3], u[:, 4]), tc.wall_k)
        self.hand_on = ope
        self.hand_x0 = self.x.clone()
        self.hand_d = torch.where(u[:, 5] < 0.5, -1.0, 1.0) * self._lerp(u[:, 1], tc.hand_d)
        self.hand_k = self._lerp(u[:, 3], tc.hand_k)
        self.hand_end = self._lerp(u[:, 4], tc.hand_hold)
        self.seg_type = typ
        self.seg_t0 = self.t

    def _forces(self, x, v, tau: float):
        """Contact and operator forces at time ``tau`` [s] into the segment."""
        tc = self.tc
        pen = (x - self.xw).clamp(min=0.0)
        f_env = torch.where(pen > 0, -self.kw * pen - tc.wall_c * v, torch.zeros_like(x))
        ramp = min(1.0, tau / tc.hand_ramp_s)
        vh = (1.0 / tc.hand_ramp_s) if tau < tc.hand_ramp_s else 0.0
        xh = self.hand_x0 + self.hand_d * ramp
        f_hand = self.hand_k * (xh - x) + tc.hand_c * (self.hand_d * vh - v)
        f_ope = torch.where(self.hand_on, f_hand, torch.zeros_like(x))
        return f_env, f_ope

    # ------------------------------------------------------------------ dynamics
    def activation(self, w):
        """The law's softmax weights as the controller applies them (``weights.task_activation``)."""
        return w if self.off_level is None else task_activation(w, self.off_level)

    def step(self, action):
        """One agent step: law (eq. 29), ``substeps`` of eq. 35, observation, reward (eq. 30).

        Returns ``(reward [N], done: bool)``; all environments end their episode together.
        """
        self.w_breve, self.fd = law.integrate(self.w_breve, self.fd, action, self.p)
        w = self.activation(law.weights(self.w_breve))
        w1, w2, w3 = w[:, 0], w[:, 1], w[:, 2]
        m, kp, kv = self.tc.mass, self.kp, self.kv
        ratio, c_d = m / self.lambda_d, self.c_d
        x, v = self.x, self.v
        tau0 = (self.t - self.seg_t0) * self.p.dt
        for j in range(self.substeps):
            tau = tau0 + j * self.dt
            f_env, f_ope = self._forces(x, v, tau)
            f_ext = f_env + f_ope
            u = (w1 * m * (kp * (self.xd - x) - kv * v) + w2 * (ratio - 1.0) * f_ext
                 - w2 * ratio * c_d * v + w3 * (self.fd - self.c_f * v))
            v = v + self.dt * (f_ext + u) / m
            x = x + self.dt * v
        self.x, self.v = x, v
        self.t += 1
        tau = (self.t - self.seg_t0) * self.p.dt
        release = self.hand_on & (tau >= self.hand_end)
        self.xd = torch.where(release, self.x, self.xd)           # x_d := the taught position
        self.hand_on = self.hand_on & ~release
        self.f_env, self.f_ope = self._forces(self.x, self.v, tau)
        self.s = law.normalize(self.xd - self.x, self.f_env, self.f_ope, self.p)
        r = law.reward(self.s, self.fd, self.p)
        done = self.t >= self.horizon
        if not done and self.t % self.seg_len == 0:
            self._begin_segment(self.t // self.seg_len)
            self.f_env, self.f_ope = self._forces(self.x, self.v, 0.0)
            self.s = law.normalize(self.xd - self.x, self.f_env, self.f_ope, self.p)
        return r, done

    # ------------------------------------------------------------------ observations
    def actor_obs(self) -> torch.Tensor:
        return law.actor_features(self.s, self.w_breve, self.fd, self.p, self.obs_mode)

    def critic_obs(self) -> torch.Tensor:
        """Privileged: the law state and what the agent cannot see (signed error, velocity, scene)."""
        base = law.actor_features(self.s, self.w_breve, self.fd, self.p, "law")
        onehot = torch.nn.functional.one_hot(self.seg_type, 3).to(DTYPE)
        tau = (self.t - self.seg_t0) / self.seg_len
        extra = torch.stack([
            ((self.xd - self.x) / self.p.e_max).clamp(-3, 3), (self.v / 0.5).clamp(-3, 3),
            ((self.xw - self.x) / 0.1).clamp(-3, 3), self.hand_on.to(DTYPE),
            torch.full_like(self.x, tau), torch.full_like(self.x, self.t / self.horizon)], dim=-1)
        return torch.cat([base, onehot, extra], dim=-1)
