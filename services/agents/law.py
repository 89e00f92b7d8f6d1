"""The adaptation law of the A3CQP agents (paper section IV, eq. 26-30), shared with training.

One implementation, in batched ``torch`` float64, serves both the six agents (one axis each,
batch of one, through :class:`AxisAdapter`) and the training environment (a batch of N point
masses): what is trained is exactly what runs.  All functions broadcast over leading dimensions.

- :func:`normalize` — eq. 26: ``s̃ = (|e_x|/ē_x, |f_env|/f̄_env, |f_ope|/f̄_ope)`` clipped to [0, 1].
- :func:`integrate` — eq. 27-29: the action ``a ∈ [-1, 1]⁴`` (clipped) is the rate of
  ``(w̆1, w̆2, w̆3, f_d)``; ``w̆ ← clip(w̆ + σ_w Δt a[:3], -σ_w/2, σ_w/2)`` (the "if" of eq. 29a-c:
  the integrator stops at its bounds), ``f_d ← clip(f_d + σ_f Δt a[3], 0, f̄_d)`` (eq. 21).
- :func:`weights` — eq. 29e: softmax, so ``w ∈ [0, 1]³`` and ``Σ w = 1`` (eq. 28).
- :func:`reward` — eq. 30 with the weights α of the config (Table III is lost).
- :func:`actor_features` — what the policy sees: the 3 inputs of eq. 26 ("paper") or those plus the
  agent's own integrator state ``(w1, w2, w3, f_d/f̄_d)`` ("law"), which the agent knows.

Sign convention of the contact force (one place): ``f_d ≥ 0`` is a magnitude on the axis; the
commanded ``f_ctc`` presses *against* the sensed contact, i.e. opposite to the measured environment
reaction ``f_env`` (in the point-mass model: towards the wall).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import torch

DTYPE = torch.float64
OBS_MODES = {"paper": 3, "law": 7}
ROT_AXES = ("rx", "ry", "rz")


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


def _t(x) -> torch.Tensor:
    return torch.as_tensor(x, dtype=DTYPE)


def normalize(e_x, f_env, f_ope, p: LawParams) -> torch.Tensor:
    """eq. 26: the normalized state ``s̃ ∈ [0, 1]³`` (last dimension), from signed axis values."""
    s = torch.stack([_t(e_x).abs() / p.e_max, _t(f_env).abs() / p.f_env_max,
                     _t(f_ope).abs() / p.f_ope_max], dim=-1)
    return s.clamp(0.0, 1.0)


def integrate(w_breve, fd, action, p: LawParams) -> tuple[torch.Tensor, torch.Tensor]:
    """eq. 29a-d and eq. 21: one agent tick of the integrators; returns the new ``(w̆, f_d)``."""
    a = _t(action).clamp(-1.0, 1.0)
    half = p.sigma_w / 2.0
    w_breve = (_t(w_breve) + p.sigma_w * p.dt * a[..., :3]).clamp(-half, half)
    fd = (_t(fd) + p.sigma_f * p.dt * a[..., 3]).clamp(0.0, p.fd_max)
    return w_breve, fd


def weights(w_breve) -> torch.Tensor:
    """eq. 29e: the softmax of ``w̆`` (last dimension)."""
    return torch.softmax(_t(w_breve), dim=-1)


def reward(s, fd, p: LawParams) -> torch.Tensor:
    """eq. 30: ``r = -α1 s̃_e - α2 s̃_ope + α3 s̃_env - α4 f_d/f̄_d`` (all terms in [0, 1])."""
    s = _t(s)
    a1, a2, a3, a4 = p.alpha
    fd_n = _t(fd) / p.fd_max if p.fd_max > 0 else torch.zeros_like(_t(fd))
    return -a1 * s[..., 0] - a2 * s[..., 2] + a3 * s[..., 1] - a4 * fd_n


def actor_features(s, w_breve, fd, p: LawParams, mode: str = "law") -> torch.Tensor:
    """The policy input: ``s̃`` ("paper", eq. 26) or ``s̃, w, f_d/f̄_d`` ("law")."""
    if mode not in OBS_MODES:
        raise ValueError(f"obs mode {mode!r} is not one of {sorted(OBS_MODES)}")
    s = _t(s)
    if mode == "paper":
        return s
    fd_n = _t(fd) / p.fd_max if p.fd_max > 0 else torch.zeros_like(_t(fd))
    return torch.cat([s, weights(w_breve), fd_n.unsqueeze(-1)], dim=-1)


def fig5_rule(s) -> torch.Tensor:
    """The hand-written rule that reads the paper's Fig. 5 (bang-bang), batched: the baseline.

    Operator force without contact → raise w2; contact with a small error → raise w3 and f_d;
    otherwise → raise w1 (and release f_d).
    """
    s = _t(s)
    e, fe, fo = s[..., 0], s[..., 1], s[..., 2]
    ik = _t([1.0, -1.0, -1.0, -1.0])
    ac = _t([-1.0, 1.0, -1.0, -1.0])
    fc = _t([-1.0, -1.0, 1.0, 1.0])
    op = ((fo > 0.1) & (fe < 0.3)).unsqueeze(-1)
    ct = ((fe > 0.05) & (e < 0.5)).unsqueeze(-1)
    return torch.where(op, ac, torch.where(ct, fc, ik))


class AdapterOutput(NamedTuple):
    w1: float
    w2: float
    w3: float
    fd: float
    action: tuple[float, float, float, float]


class AxisAdapter:
    """One agent's law for one local axis: observation → policy → integrators → ``(w, f_d)``.

    ``policy`` is a callable mapping the actor features (a float64 tensor of shape ``[F]``) to an
    action in [-1, 1]⁴ (e.g. :meth:`services.agents.policy.ActorCritic.act`); ``obs_mode`` is the
    policy's input mode (taken from the policy when it has an ``obs_mode`` attribute).
    """

    def __init__(self, cfg, axis: str, policy=None, obs_mode: str | None = None):
        self.axis = axis
        self.params = law_params(cfg, axis)
        self.policy = policy
        self._act = getattr(policy, "act", policy)
        self.obs_mode = obs_mode or getattr(policy, "obs_mode", "law")
        self.reset()

    def reset(self) -> None:
        self.w_breve = _t(self.params.w_breve0).clone()
        self.fd = _t(self.params.fd0).clone()
        self.last_s = torch.zeros(3, dtype=DTYPE)

    @property
    def weights(self) -> torch.Tensor:
        return weights(self.w_breve)

    def features(self, s) -> torch.Tensor:
        return actor_features(s, self.w_breve, self.fd, self.params, self.obs_mode)

    def apply(self, action) -> AdapterOutput:
        """Integrate one given action (the agent's and the environment's common step)."""
        a = _t(action).clamp(-1.0, 1.0)
        self.w_breve, self.fd = integrate(self.w_breve, self.fd, a, self.params)
        w = weights(self.w_breve)
        return AdapterOutput(float(w[0]), float(w[1]), float(w[2]), float(self.fd),
                             tuple(float(v) for v in a))

    def tick(self, obs) -> AdapterOutput:
        """One 100 Hz tick from ``obs = (e_x, f_env, f_ope)`` of this axis (signed, SI units)."""
        if self.policy is None:
            raise RuntimeError("AxisAdapter.tick needs a policy")
        e_x, f_env, f_ope = obs
        s = normalize(e_x, f_env, f_ope, self.params)
        self.last_s = s
        with torch.no_grad():
            action = self._act(self.features(s))
        return self.apply(action)
