"""The adaptation law of the A3CQP agents (paper section IV, eq. 26-30), shared with training.

One implementation serves both the six agents (one axis each, through :class:`AxisAdapter`, on
``numpy``: an agent never imports ``torch``, so that a restarted one rejoins in well under a
second) and the training environment (a batch of N point masses as ``torch`` tensors): what is
trained is exactly what runs.  Every function takes numpy arrays, Python numbers or torch tensors
and answers in the same kind (:func:`backend`), in float64, bit-identical in both (tested), and
broadcasts over leading dimensions.

- :func:`normalize` — eq. 26: ``s̃ = (|e_x|/ē_x, |f_env|/f̄_env, |f_ope|/f̄_ope)`` clipped to [0, 1].
- :func:`integrate` — eq. 27-29: the action ``a ∈ [-1, 1]⁴`` (clipped) is the rate of
  ``(w̆1, w̆2, w̆3, f_d)``; ``w̆ ← clip(w̆ + σ_w Δt a[:3], -σ_w/2, σ_w/2)`` (the "if" of eq. 29a-c:
  the integrator stops at its bounds), ``f_d ← clip(f_d + σ_f Δt a[3], 0, f̄_d)`` (eq. 21).
- :func:`weights` — eq. 29e: softmax, so ``w ∈ [0, 1]³`` and ``Σ w = 1`` (eq. 28).
- :func:`reward` — eq. 30 with the weights α of the config (Table III is lost).
- :func:`actor_features` — what the policy sees: the 3 inputs of eq. 26 ("paper"); those and the
  axis's kind (:func:`axis_kind`, "axis"); or those of eq. 26 and the agent's own integrator state
  ``(w1, w2, w3, f_d/f̄_d)`` ("law").  All of it is known to the agent.

Sign convention of the contact force (one place): ``f_d ≥ 0`` is a magnitude on the axis; the
commanded ``f_ctc`` presses *against* the sensed contact, i.e. opposite to the measured environment
reaction ``f_env`` (in the point-mass model: towards the wall).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from typing import NamedTuple

import numpy as np

from services.agents.config import AXES

OBS_MODES = {"paper": 3, "axis": 4, "law": 7}
ROT_AXES = AXES[3:]


class _Numpy:
    """The array operations of the law on numpy float64 (the agents)."""

    @staticmethod
    def asarray(x):
        return np.asarray(x, dtype=np.float64)

    @staticmethod
    def stack(xs):
        return np.stack(xs, axis=-1)

    @staticmethod
    def concat(xs):
        return np.concatenate(xs, axis=-1)

    where = staticmethod(np.where)
    exp = staticmethod(np.exp)

    @staticmethod
    def amax(x):
        return x.max(axis=-1, keepdims=True)


class _Torch:
    """The same on torch float64 tensors (the batched training environment)."""

    def __init__(self, torch):
        self.torch = torch

    def asarray(self, x):
        return self.torch.as_tensor(x, dtype=self.torch.float64)

    def stack(self, xs):
        return self.torch.stack(xs, dim=-1)

    def concat(self, xs):
        return self.torch.cat(xs, dim=-1)

    def where(self, cond, a, b):
        return self.torch.where(cond, a, b)

    def exp(self, x):
        # numpy's exp, not torch's: the two libms differ in the last bit on some CPUs (AMD EPYC,
        # AVX2), and the agents compute the law on numpy. The law is never differentiated.
        return self.torch.from_numpy(NUMPY.exp(x.numpy()))

    def amax(self, x):
        return self.torch.amax(x, -1, keepdim=True)


NUMPY = _Numpy()
_TORCH: list[_Torch] = []


def torch_backend() -> _Torch:
    """The torch operations (imports torch: for training only)."""
    if not _TORCH:
        import torch

        _TORCH.append(_Torch(torch))
    return _TORCH[0]


def backend(*xs):
    """torch's operations when any argument is a torch tensor, else numpy's (torch never imported)."""
    torch = sys.modules.get("torch")
    if torch is not None and any(isinstance(x, torch.Tensor) for x in xs):
        return torch_backend()
    return NUMPY


@dataclasses.dataclass(frozen=True)
class LawParams:
    """Everything the law needs for one axis; recorded in a policy checkpoint and checked on load."""

    e_max: float
    f_env_max: float
    f_ope_max: float
    fd_max: float
    sigma_w: float
    sigma_f: float
    dt: float
    w_breve0: tuple[float, float, float]
    fd0: float
    alpha: tuple[float, float, float, float]

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> LawParams:
        d = dict(d)
        d["w_breve0"] = tuple(float(v) for v in d["w_breve0"])
        d["alpha"] = tuple(float(v) for v in d["alpha"])
        return cls(**{k: d[k] for k in (f.name for f in dataclasses.fields(cls))})

    def mismatch(self, other: LawParams, keys=("sigma_w", "sigma_f", "dt")) -> list[str]:
        """Names of the parameters (of ``keys``) that differ from ``other`` beyond rounding."""
        return [k for k in keys
                if not math.isclose(getattr(self, k), getattr(other, k), rel_tol=1e-9, abs_tol=1e-12)]

    def scaled_like(self, other: LawParams) -> bool:
        """True when the two share the normalized law: same σ_w, Δt and σ_f / f̄_d sweep time."""
        same = not self.mismatch(other, ("sigma_w", "dt"))
        sweep = (self.sigma_f / self.fd_max) if self.fd_max else 0.0
        sweep_o = (other.sigma_f / other.fd_max) if other.fd_max else 0.0
        return same and math.isclose(sweep, sweep_o, rel_tol=1e-9)


def law_params(cfg, axis: str = "x") -> LawParams:
    """The law's parameters for ``axis`` from a loaded config (``cfg.agents``, ``cfg.clock``)."""
    a, clock = cfg.agents, cfg.clock
    rot = axis in ROT_AXES
    return LawParams(
        e_max=a.e_max_rot if rot else a.e_max,
        f_env_max=a.f_env_max_rot if rot else a.f_env_max,
        f_ope_max=a.f_ope_max_rot if rot else a.f_ope_max,
        fd_max=a.fd_max_rot if rot else a.fd_max,
        sigma_w=a.sigma_w,
        sigma_f=a.sigma_f_rot if rot else a.sigma_f,
        dt=clock.dt * clock.agent_decimation,
        w_breve0=tuple(a.w_breve0),
        fd0=min(a.fd0, a.fd_max_rot if rot else a.fd_max),
        alpha=tuple(a.alpha),
    )


def axis_kind(cfg, axis: str) -> float:
    """1.0 along an axis FC presses along (``controller.fd_default_sign`` nonzero: the tool axis),
    0.0 along one where FC holds zero force (the other five, with ``controller.fc_press_walls``
    off): the fourth input of the "axis" features, from the configuration every agent reads."""
    return 1.0 if cfg.controller.fd_default_sign[AXES.index(axis)] != 0.0 else 0.0


def normalize(e_x, f_env, f_ope, p: LawParams):
    """eq. 26: the normalized state ``s̃ ∈ [0, 1]³`` (last dimension), from signed axis values."""
    xp = backend(e_x, f_env, f_ope)
    s = xp.stack([abs(xp.asarray(e_x)) / p.e_max, abs(xp.asarray(f_env)) / p.f_env_max,
                  abs(xp.asarray(f_ope)) / p.f_ope_max])
    return s.clip(0.0, 1.0)


def integrate(w_breve, fd, action, p: LawParams):
    """eq. 29a-d and eq. 21: one agent tick of the integrators; returns the new ``(w̆, f_d)``."""
    xp = backend(w_breve, fd, action)
    a = xp.asarray(action).clip(-1.0, 1.0)
    half = p.sigma_w / 2.0
    w_breve = (xp.asarray(w_breve) + p.sigma_w * p.dt * a[..., :3]).clip(-half, half)
    fd = (xp.asarray(fd) + p.sigma_f * p.dt * a[..., 3]).clip(0.0, p.fd_max)
    return w_breve, fd


def weights(w_breve):
    """eq. 29e: the softmax of ``w̆`` (last dimension), written out so that both backends round alike."""
    xp = backend(w_breve)
    w_breve = xp.asarray(w_breve)
    z = xp.exp(w_breve - xp.amax(w_breve))
    return z / (z[..., 0:1] + z[..., 1:2] + z[..., 2:3])


def _fd_normalized(fd, p: LawParams, xp):
    fd = xp.asarray(fd)
    return fd / p.fd_max if p.fd_max > 0 else 0.0 * fd


def reward(s, fd, p: LawParams):
    """eq. 30: ``r = -α1 s̃_e - α2 s̃_ope + α3 s̃_env - α4 f_d/f̄_d`` (all terms in [0, 1])."""
    xp = backend(s, fd)
    s = xp.asarray(s)
    a1, a2, a3, a4 = p.alpha
    return -a1 * s[..., 0] - a2 * s[..., 2] + a3 * s[..., 1] - a4 * _fd_normalized(fd, p, xp)


def actor_features(s, w_breve, fd, p: LawParams, mode: str = "law", w=None, kind=None):
    """The policy input: ``s̃`` ("paper", eq. 26), ``s̃, kind`` ("axis": ``kind`` the axis's
    :func:`axis_kind`, a number or one per state) or ``s̃, w, f_d/f̄_d`` ("law"); ``w``: the
    weights of ``w_breve`` when the caller has them already (``weights(w_breve)``)."""
    if mode not in OBS_MODES:
        raise ValueError(f"obs mode {mode!r} is not one of {sorted(OBS_MODES)}")
    xp = backend(s, w_breve, fd, kind)
    s = xp.asarray(s)
    if mode == "paper":
        return s
    if mode == "axis":
        if kind is None:
            raise ValueError("the 'axis' features need the axis's kind (axis_kind)")
        return xp.concat([s, 0.0 * s[..., :1] + xp.asarray(kind)[..., None]])
    w = weights(xp.asarray(w_breve)) if w is None else xp.asarray(w)
    return xp.concat([s, w, _fd_normalized(fd, p, xp)[..., None]])


RULE_OPERATOR, RULE_OPERATOR_CONTACT = 0.1, 0.3   # the rule's AC: s_ope above, s_env below
RULE_CONTACT, RULE_ERROR = 0.05, 0.5               # its FC: s_env above, s_e below


def fig5_rule(s):
    """The hand-written rule that reads the paper's Fig. 5 (bang-bang), batched: the baseline.

    Operator force without contact → raise w2; contact with a small error → raise w3 and f_d;
    otherwise → raise w1 (and release f_d).
    """
    xp = backend(s)
    s = xp.asarray(s)
    e, fe, fo = s[..., 0], s[..., 1], s[..., 2]
    ik = xp.asarray([1.0, -1.0, -1.0, -1.0])
    ac = xp.asarray([-1.0, 1.0, -1.0, -1.0])
    fc = xp.asarray([-1.0, -1.0, 1.0, 1.0])
    op = ((fo > RULE_OPERATOR) & (fe < RULE_OPERATOR_CONTACT))[..., None]
    ct = ((fe > RULE_CONTACT) & (e < RULE_ERROR))[..., None]
    return xp.where(op, ac, xp.where(ct, fc, ik))


def fig5_rule_contested(s):
    """Where the rule presses on (FC) against an operator's force: contact and an operator together,
    which the paper's Fig. 5 does not settle (AC rises only with a low f_env, FC only with a low
    f_ope).  The trainer's warm start does not imitate the rule there."""
    xp = backend(s)
    s = xp.asarray(s)
    return (s[..., 2] > RULE_OPERATOR) & (s[..., 1] >= RULE_OPERATOR_CONTACT)


class AdapterOutput(NamedTuple):
    w1: float
    w2: float
    w3: float
    fd: float
    action: tuple[float, float, float, float]


class AxisAdapter:
    """One agent's law for one local axis: observation → policy → integrators → ``(w, f_d)``.

    ``policy`` is a callable mapping the actor features (float64, shape ``[F]``) to an action in
    [-1, 1]⁴ (e.g. :meth:`services.agents.runtime_policy.RuntimeActor.act`); ``obs_mode`` is the
    policy's input mode (taken from the policy when it has an ``obs_mode`` attribute).  The state is
    kept on ``xp`` (:data:`NUMPY`; the torch backend for the training mode, whose sampler and
    segments are tensors).
    """

    def __init__(self, cfg, axis: str, policy=None, obs_mode: str | None = None, xp=NUMPY):
        self.cfg, self.axis = cfg, axis
        self.params = law_params(cfg, axis)
        self.policy = policy
        self.xp = xp
        self._act = getattr(policy, "act", policy)
        self.obs_mode = obs_mode or getattr(policy, "obs_mode", "law")
        self.kind = axis_kind(cfg, axis)
        self.reset()

    def with_policy(self, policy) -> AxisAdapter:
        """The same law on ``policy`` (a hot swap between two ticks): the integrators carry on."""
        new = AxisAdapter(self.cfg, self.axis, policy, xp=self.xp)
        new.w_breve, new.fd = self.w_breve, self.fd
        return new

    def reset(self) -> None:
        self.w_breve = self.xp.asarray(self.params.w_breve0)
        self.fd = self.xp.asarray(self.params.fd0)
        self.last_s = self.xp.asarray([0.0, 0.0, 0.0])

    @property
    def weights(self):
        return weights(self.w_breve)

    def features(self, s):
        return actor_features(s, self.w_breve, self.fd, self.params, self.obs_mode, kind=self.kind)

    def apply(self, action) -> AdapterOutput:
        """Integrate one given action (the agent's and the environment's common step)."""
        a = self.xp.asarray(action).clip(-1.0, 1.0)
        self.w_breve, self.fd = integrate(self.w_breve, self.fd, a, self.params)
        w = weights(self.w_breve)
        return AdapterOutput(float(w[0]), float(w[1]), float(w[2]), float(self.fd),
                             tuple(float(v) for v in a))

    def tick(self, obs) -> AdapterOutput:
        """One 100 Hz tick from ``obs = (e_x, f_env, f_ope)`` of this axis (signed, SI units)."""
        if self.policy is None:
            raise RuntimeError("AxisAdapter.tick needs a policy")
        e_x, f_env, f_ope = obs
        s = normalize(self.xp.asarray(e_x), f_env, f_ope, self.params)
        self.last_s = s
        return self.apply(self._act(self.features(s)))
