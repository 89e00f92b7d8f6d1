"""The 1-DoF point mass of eq. 35 with its scenarios, batched (no loop per environment).

It is one local axis of the deployed controller (QP 24 with eq. 4; the per-axis closed loop in the
docstring of :mod:`services.controller.stacked_tasks`), with the controller's own gains:

``Λ ẍ = f_ext + w1 Λ (K_p e_x - K_v ẋ) + w2 (Λ/Λ_d - 1) f_ext - w2 (Λ/Λ_d) C_d ẋ + w3 s (f_d - c_f ẋ)``,

``K_p`` = ``controller.kp``, ``K_v = 2 √K_p`` (eq. 10-11), ``Λ_d`` = ``controller.lambda_d_lin``,
``C_d`` = ``controller.cd_lin`` (eq. 17), ``c_f`` = ``controller.fc_damping_lin`` (FC's damping),
``Λ`` = ``training.mass`` (the Panda's translational
Cartesian mass), ``w`` = the law's softmax (eq. 29e) through
:func:`services.controller.weights.task_activation` at ``controller.task_off_share`` (as the
controller applies it), ``f_ext = f_env + f_ope``, ``ẍ_pd = 0``.  Eq. 35 as printed is this loop with
``C_d ẋ`` for ``(Λ/Λ_d) C_d ẋ`` (equal when ``Λ = Λ_d``).  Physics at ``clock.dt`` (1 kHz,
semi-implicit Euler), ``clock.agent_decimation`` sub-steps per agent step (100 Hz) with the weights
held.

FC's direction ``s`` (the controller's :class:`~services.controller.tasks.ContactForceTask`): 1
along an axis FC presses (the tool axis), 0 along one where it holds zero force, undamped (the
other five axes); each episode is one or the other (``training.p_pressing_axis``, the last number
of its scenario), since the six agents share one policy.

Geometry: the only wall is on the +x side; ``f_env = -k (x - x_w) - c ẋ`` while penetrated (the
reaction pushes back, ≤ 0) and ``f_d`` presses towards +x, against the sensed reaction (the sign
convention of :mod:`services.agents.law`).  The operator is a hand spring-damper
``f_ope = k_h (x_h - x) + c_h (ẋ_h - ẋ)`` whose position ramps ``d`` away from the grab point.

Scenarios: an episode is ``segments`` segments; at the start of each, the type
is drawn (free / contact / operator / contact+operator) and set up from the *current* state:
- free: ``x_d`` jumps by ±``free_jump``; the wall moves to ``free_wall`` beyond ``x_d``; when the
  segment begins with the mass pressing on the wall, the wall stays and ``x_d`` jumps
  ``retreat_jump`` off it (the peg leaving the hole for its approach pose: contact
  with a large error, where IK must take over again);
- contact: the wall is ``contact_wall`` ahead, ``x_d`` is ``contact_depth`` behind it;
- operator: no wall (1 m away); the hand pulls ``hand_d`` (either way) for ``hand_hold`` s and lets
  go; on release ``x_d`` becomes the taught position (the current ``x``);
- contact+operator: set up as contact; ``grab_s`` into the segment, with the tool pressing on the
  wall, the hand grabs it where it is and pulls it ``hand_d`` off the wall for ``grab_hold`` s, then
  lets go as in an operator segment (the peg disengaged by hand, a polishing disc lifted).
All random numbers of an episode are drawn at reset from the environment's own scenario seed, so
that any environment of a batch can be replayed alone (the scalar wrapper) bit for bit.

Arrays: the state is kept in float64 numpy arrays, which cost a third of what torch costs per
operation on [N] arrays (the law of :mod:`services.agents.law` runs on either, bit for bit alike);
it is read and written as torch tensors (:class:`TorchView`: no copy), and ``step`` takes and
returns torch tensors.  The sub-steps of eq. 35 and the forces are compiled (:mod:`training.eq35`):
as array operations they were the largest share of a training iteration.
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

from services.agents import law
from services.controller.weights import activation_level, task_activation
from training import eq35
from training.scenario import (
    CONTACT,
    CONTACT_OPERATOR,
    FREE,
    N_UNIFORMS,
    OPERATOR,
    SEGMENT_FLAGS,
    check_segment_mix,
    draw_scenario,
    fc_direction,
    segment_type,
)

DTYPE = torch.float64   # the environment and the law on it run in float64

CRITIC_EXTRA = 9        # privileged critic inputs beyond the actor's "law" features


def as_array(value) -> np.ndarray:
    """A torch tensor's numpy view (no copy), or ``value`` as an array."""
    return value.detach().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)


class TorchView:
    """An attribute stored as a numpy array in ``_<name>``, read as a torch tensor on the same memory
    and written from a tensor or an array.  The arrays are replaced, never changed in place, so a
    tensor once read keeps its values."""

    def __set_name__(self, owner, name):
        self.key = "_" + name

    def __get__(self, obj, owner=None):
        return self if obj is None else torch.from_numpy(obj.__dict__[self.key])

    def __set__(self, obj, value):
        obj.__dict__[self.key] = as_array(value)


class PointMassBatch:
    """N point masses with the adaptation law; ``step(action)`` is one 100 Hz agent step."""

    x, v, xd, fd, w_breve, s, f_env, f_ope = (TorchView() for _ in range(8))         # state
    press = TorchView()     # FC's direction s per environment (training.p_pressing_axis)
    kind = TorchView()      # the axis's kind (law.axis_kind): press at the episode's start
    xw, kw, seg_type, hand_on, hand_x0, hand_d, hand_k, hand_t0, hand_end, u, push = (
        TorchView() for _ in range(11))                                                      # scene

    def __init__(self, cfg, n: int, obs_mode: str = "law"):
        self.cfg, self.n, self.obs_mode = cfg, int(n), obs_mode
        self.tc = cfg.training
        check_segment_mix(self.tc)
        self.p = law.law_params(cfg, "x")
        self.dt = cfg.clock.dt
        c = cfg.controller              # the deployed controller's gains: one source of truth
        m = self.tc.mass
        self.gains = eq35.Gains(m=m, kp=c.kp, kv=2.0 * float(np.sqrt(c.kp)), c_f=c.fc_damping_lin,
                                ratio=m / c.lambda_d_lin, c_d=c.cd_lin, contact_force=c.contact_force)
        self.press_walls = bool(c.fc_press_walls)
        self.off_level = activation_level(cfg) or None  # the controller's task_activation level
        self.substeps = cfg.clock.agent_decimation
        self.seg_len = max(1, round(self.tc.episode_s / self.tc.segments / self.p.dt))
        self.horizon = self.seg_len * self.tc.segments
        z = np.zeros(self.n)
        self._x, self._v, self._xd, self._fd = z.copy(), z.copy(), z.copy(), z.copy()
        self._w_breve = np.zeros((self.n, 3))
        self._w = self._w_of = None             # eq. 29e of _w_breve, once per array (_weights)
        self.t = 0
        self.seeds = [0] * self.n
        self._u = np.zeros((self.n, 4 + self.tc.segments * N_UNIFORMS + 1))
        self._press, self._latch = np.ones(self.n), np.zeros(self.n, dtype=bool)
        self._kind = self._press.copy()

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
        self._u = np.stack([draw_scenario(s, self.tc.segments) for s in seeds]).astype(np.float64)
        self._press, self._latch = fc_direction(self._u, self.tc, self.press_walls)
        self._kind = self._press.copy()         # _press may change in a contact (fc_press_walls)
        z = np.zeros(self.n)
        self._x, self._v, self._xd = z.copy(), z.copy(), z.copy()
        half = self.p.sigma_w / 2
        if self.tc.random_init:
            self._w_breve = -half + 2 * half * self._u[:, 0:3]
            self._fd = self.p.fd_max * self._u[:, 3]
        else:
            self._w_breve = np.tile(np.asarray(self.p.w_breve0, dtype=np.float64), (self.n, 1))
            self._fd = np.full(self.n, self.p.fd0, dtype=np.float64)
        self.t = 0
        self._xw = np.full(self.n, 1.0)
        self._kw = np.full(self.n, 1.0)
        self._seg_type = np.zeros(self.n, dtype=np.int64)
        self._hand_on = np.zeros(self.n, dtype=bool)
        self._hand_x0, self._hand_d = z.copy(), z.copy()
        self._hand_k, self._hand_t0, self._hand_end = z.copy(), z.copy(), z.copy()
        self._push = z.copy()               # no scenario pushes; hand-made test situations do
        self._begin_segment(0)
        self._sense(0.0)

    def _begin_segment(self, k: int) -> None:
        tc, x = self.tc, self._x
        u = self._u[:, 4 + k * N_UNIFORMS: 4 + (k + 1) * N_UNIFORMS]
        typ = segment_type(u[:, 0], tc.p_free, tc.p_contact, tc.p_contact_operator)
        free, ope, pressed = typ == FREE, typ == OPERATOR, typ == CONTACT_OPERATOR
        ctc = (typ == CONTACT) | pressed
        retreat = free & (x > self._xw)             # pressing on the wall: the wall stays, the target
        xd_free = np.where(retreat, x - self._lerp(u[:, 1], tc.retreat_jump),   # is off it
                           x + tc.free_jump * (2 * u[:, 1] - 1))
        xw_ctc = x + self._lerp(u[:, 1], tc.contact_wall)
        self._xd = np.where(free, xd_free, np.where(ctc, xw_ctc + self._lerp(u[:, 3], tc.contact_depth),
                                                    self._xd))
        self._kw = np.where(retreat, self._kw, self._lerp(np.where(free, u[:, 3], u[:, 4]), tc.wall_k))
        self._xw = np.where(retreat, self._xw, np.where(free, xd_free + self._lerp(u[:, 2], tc.free_wall),
                                                        np.where(ctc, xw_ctc, x + 1.0)))
        self._hand_on = ope | pressed
        self._hand_x0 = x.copy()
        self._hand_d = np.where(pressed, -self._lerp(u[:, 5], tc.hand_d),          # off the wall
                                np.where(u[:, 5] < 0.5, -1.0, 1.0) * self._lerp(u[:, 1], tc.hand_d))
        self._hand_k = self._lerp(u[:, 3], tc.hand_k)
        grab = np.round(self._lerp(u[:, 2], tc.grab_s) / self.p.dt) * self.p.dt   # on an agent step
        self._hand_t0 = np.where(pressed, grab, 0.0)
        self._hand_end = np.where(pressed, grab + self._lerp(u[:, 4], tc.grab_hold),
                                  self._lerp(u[:, 4], tc.hand_hold))
        self._seg_type = typ
        self.seg_t0 = self.t

    def scene(self) -> eq35.Scene:
        """The scenario's force model now, for :mod:`training.eq35`."""
        tc = self.tc
        return eq35.Scene(self._xw, self._kw, self._hand_on, self._hand_t0, self._hand_x0, self._hand_d,
                          self._hand_k, self._push, tc.wall_c, tc.hand_c, tc.hand_ramp_s)

    def _sense(self, tau: float) -> None:
        """The forces at ``tau`` and eq. 26 from them."""
        self._f_env, self._f_ope = eq35.forces(self._x, self._v, tau, self.scene())
        self._s = law.normalize(self._xd - self._x, self._f_env, self._f_ope, self.p)

    # ------------------------------------------------------------------ dynamics
    def activation(self, w):
        """The law's softmax weights as the controller applies them (``weights.task_activation``)."""
        return w if self.off_level is None else task_activation(w, self.off_level)

    def step(self, action):
        """One agent step: law (eq. 29), ``substeps`` of eq. 35, observation, reward (eq. 30).

        Returns ``(reward [N], done: bool)``; all environments end their episode together.
        """
        self._w_breve, self._fd = law.integrate(self._w_breve, self._fd, as_array(action), self.p)
        self._x, self._v = self._substeps(self.activation(self._weights()))
        self.t += 1
        tau = (self.t - self.seg_t0) * self.p.dt
        grabs = self._hand_on & (self._hand_t0 == tau)
        if grabs.any():                                             # the hand takes the tool where it is
            self._hand_x0 = np.where(grabs, self._x, self._hand_x0)
        release = self._hand_on & (tau >= self._hand_end)
        self._xd = np.where(release, self._x, self._xd)            # x_d := the taught position
        self._hand_on = self._hand_on & ~release
        self._sense(tau)
        r = law.reward(self._s, self._fd, self.p)
        done = self.t >= self.horizon
        if not done and self.t % self.seg_len == 0:
            self._begin_segment(self.t // self.seg_len)
            self._sense(0.0)
        return torch.from_numpy(r), done

    def _substeps(self, w: np.ndarray):
        """``substeps`` of eq. 35 at ``clock.dt`` with the activations ``w`` [N, 3] held
        (:func:`training.eq35.substeps`); the new ``(x, v)``."""
        tau0 = (self.t - self.seg_t0) * self.p.dt
        if self._latch.any():   # the kernel may set press: arrays are replaced, never changed
            self._press, self._latch = self._press.copy(), self._latch.copy()
        return eq35.substeps(self._x, self._v, self._xd, self._fd, w, self._press, self._latch, tau0,
                             self.dt, self.substeps, self.gains, self.scene())

    def _weights(self) -> np.ndarray:
        """eq. 29e of the current ``w̆``, computed once per ``w̆`` (the arrays are replaced, never
        changed in place, so the same array means the same weights)."""
        if self._w_of is not self._w_breve:
            self._w, self._w_of = law.weights(self._w_breve), self._w_breve
        return self._w

    # ------------------------------------------------------------------ observations
    def actor_obs(self, mode: str | None = None) -> torch.Tensor:
        """The actor's features (``mode``: another observation mode than the batch's)."""
        return torch.from_numpy(self._actor_obs(mode))

    def _actor_obs(self, mode: str | None = None) -> np.ndarray:
        return law.actor_features(self._s, self._w_breve, self._fd, self.p, mode or self.obs_mode,
                                  w=self._weights(), kind=self._kind)

    def observations(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actor_obs(), critic_obs())``, the law's features computed once for both."""
        base = self._actor_obs("law")
        actor = base if self.obs_mode == "law" else self._actor_obs()
        return torch.from_numpy(actor), torch.from_numpy(self._critic_obs(base))

    def critic_obs(self) -> torch.Tensor:
        """Privileged: the law state and what the agent cannot see (signed error, velocity, scene)."""
        return torch.from_numpy(self._critic_obs(self._actor_obs("law")))

    def _critic_obs(self, base: np.ndarray) -> np.ndarray:
        """``[base, the segment's flags, the signed error, the velocity, the wall's distance (these
        three scaled and clipped to ±3), the hand (0/1), the share of the segment and of the
        episode gone]``."""
        return _critic_features(base, SEGMENT_FLAGS, self._seg_type, self._xd, self._x, self._v, self._xw,
                                self._hand_on, self.p.e_max, (self.t - self.seg_t0) / self.seg_len,
                                self.t / self.horizon)


@njit(cache=True)
def _critic_features(base, flags, seg_type, xd, x, v, xw, hand_on, e_max, tau, episode_share):
    """:meth:`PointMassBatch._critic_obs` in one pass over the environments (compiled)."""
    n, nb, nf = base.shape[0], base.shape[1], flags.shape[1]
    out = np.empty((n, nb + CRITIC_EXTRA))
    for i in range(n):
        out[i, :nb] = base[i]
        out[i, nb:nb + nf] = flags[seg_type[i]]
        k = nb + nf
        out[i, k] = min(max((xd[i] - x[i]) / e_max, -3.0), 3.0)
        out[i, k + 1] = min(max(v[i] / 0.5, -3.0), 3.0)
        out[i, k + 2] = min(max((xw[i] - x[i]) / 0.1, -3.0), 3.0)
        out[i, k + 3] = 1.0 if hand_on[i] else 0.0
        out[i, k + 4] = tau
        out[i, k + 5] = episode_share
    return out
