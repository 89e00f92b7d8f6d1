"""The adaptation policy: a small actor-critic, and its checkpoint format (shared with the trainer).

- :class:`Actor` — what the agent runs: actor features (see :func:`services.agents.law.actor_features`)
  → Gaussian with mean ``tanh(MLP)`` ∈ (-1, 1)⁴ and a state-independent std; at run time the mean.
- :class:`Critic` — ``V``: on the actor's features, sharing the actor's trunk as in the paper
  (``shared=True``), or on privileged training-only inputs (``critic_dim`` > actor's; never deployed).
- Checkpoint: ``{"format", "format_version", "version", "obs_mode", "hidden", "critic_dim", "shared",
  "law", "actor", "critic", "sha256", "meta"}``; :func:`load_checkpoint` validates it (format, shapes,
  finite values, hash, law parameters) and raises :class:`PolicyError` with a clear message.
- :func:`params_to_list` / :func:`params_from_list` — the actor's parameters as plain
  ``{"name", "shape", "values"}`` records (for the bus).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import torch
from torch import nn

from services.agents.law import OBS_MODES, LawParams

FORMAT = "a3cqp-policy"
FORMAT_VERSION = 1
N_ACTIONS = 4


class PolicyError(ValueError):
    """A checkpoint or parameter set is corrupt, malformed or does not match the law."""


def _mlp(n_in: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers, last = [], n_in
    for h in hidden:
        layers += [nn.Linear(last, h), nn.Tanh()]
        last = h
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """π(a|s̃): mean ``tanh(head(trunk(s)))`` and ``exp(log_std)``."""

    def __init__(self, obs_mode: str = "law", hidden=(64, 64), log_std0: float = -0.5):
        super().__init__()
        if obs_mode not in OBS_MODES:
            raise PolicyError(f"obs_mode {obs_mode!r} is not one of {sorted(OBS_MODES)}")
        self.obs_mode, self.hidden = obs_mode, tuple(int(h) for h in hidden)
        self.trunk = _mlp(OBS_MODES[obs_mode], self.hidden)
        self.head = nn.Linear(self.hidden[-1], N_ACTIONS)
        self.log_std = nn.Parameter(torch.full((N_ACTIONS,), float(log_std0)))

    def forward(self, obs: torch.Tensor):
        loc = torch.tanh(self.head(self.trunk(obs.float())))
        scale = self.log_std.clamp(-5.0, 1.0).exp().expand_as(loc)
        return loc, scale

    @torch.no_grad()
    def act(self, features) -> torch.Tensor:
        """The deterministic action (the mean), float64, for the agents and evaluation."""
        return self.forward(torch.as_tensor(features))[0].double()



class Critic(nn.Module):
    """V(s): on its own inputs, or on the actor's trunk (shared layers, the paper's variant)."""

    def __init__(self, n_in: int, hidden=(64, 64), shared_trunk: nn.Module | None = None):
        super().__init__()
        self.shared = shared_trunk is not None
        self.trunk = shared_trunk if self.shared else _mlp(n_in, tuple(hidden))
        self.head = nn.Linear(tuple(hidden)[-1], 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(obs.float()))


def build(obs_mode: str = "law", hidden=(64, 64), critic_dim: int | None = None,
          shared: bool = False) -> tuple[Actor, Critic]:
    """An actor and its critic; ``shared`` makes the critic use the actor's trunk and inputs."""
    actor = Actor(obs_mode, hidden)
    if shared:
        critic = Critic(OBS_MODES[obs_mode], hidden, shared_trunk=actor.trunk)
    else:
        critic = Critic(critic_dim or OBS_MODES[obs_mode], hidden)
    return actor, critic


def _own_state(module: nn.Module, skip_prefix: str | None = None) -> dict:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()
            if not (skip_prefix and k.startswith(skip_prefix))}


def state_hash(actor_state: dict, critic_state: dict, header: dict) -> str:
    """sha256 over the header (JSON, sorted) and every tensor (name, shape, float64 bytes)."""
    h = hashlib.sha256(json.dumps(header, sort_keys=True).encode())
    for part in (actor_state, critic_state):
        for k in sorted(part):
            t = part[k].detach().cpu().to(torch.float64).contiguous()
            h.update(k.encode())
            h.update(str(tuple(t.shape)).encode())
            h.update(t.numpy().tobytes())
    return h.hexdigest()


def make_checkpoint(actor: Actor, critic: Critic | None, law_params: LawParams, version: int = 1,
                    meta: dict | None = None) -> dict:
    actor_state = _own_state(actor)
    shared = bool(critic is not None and critic.shared)
    critic_state = _own_state(critic, "trunk." if shared else None) if critic is not None else {}
    critic_dim = None if (critic is None or shared) else critic.trunk[0].in_features
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "version": int(version),
              "obs_mode": actor.obs_mode, "hidden": list(actor.hidden), "critic_dim": critic_dim,
              "shared": shared, "law": law_params.as_dict()}
    return {**header, "actor": actor_state, "critic": critic_state,
            "sha256": state_hash(actor_state, critic_state, header), "meta": dict(meta or {})}


def save_checkpoint(path, actor, critic, law_params, version=1, meta=None) -> dict:
    ckpt = make_checkpoint(actor, critic, law_params, version, meta)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, path)
    return ckpt


def check_law(ckpt_law: LawParams, expected: LawParams, strict: bool = True) -> None:
    """Raise :class:`PolicyError` when the checkpoint's law differs from the running one.

    ``strict``: same bounds, σ's and Δt (the axis kind it was trained for); otherwise only the
    normalized law must agree (σ_w, Δt and the f_d sweep time), as for the rotational axes.
    """
    if strict:
        bad = ckpt_law.mismatch(expected, ("e_max", "f_env_max", "f_ope_max", "fd_max",
                                           "sigma_w", "sigma_f", "dt"))
        if bad:
            raise PolicyError("checkpoint law parameters differ from the config: " + ", ".join(
                f"{k}={getattr(ckpt_law, k)} (config {getattr(expected, k)})" for k in bad))
    elif not ckpt_law.scaled_like(expected):
        raise PolicyError("checkpoint law (σ_w, Δt, σ_f/f̄_d) does not match the config's")


def validate_checkpoint(ckpt, expected_law: LawParams | None = None, strict: bool = True):
    """Check a loaded checkpoint dict and build its modules: returns ``(actor, critic, law)``."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise PolicyError("not an a3cqp policy checkpoint (missing or wrong 'format')")
    if ckpt.get("format_version") != FORMAT_VERSION:
        raise PolicyError(f"checkpoint format_version {ckpt.get('format_version')!r}, "
                          f"this code reads {FORMAT_VERSION}")
    for key in ("version", "obs_mode", "hidden", "critic_dim", "shared", "law", "actor", "critic",
                "sha256"):
        if key not in ckpt:
            raise PolicyError(f"checkpoint lacks {key!r}")
    header = {k: ckpt[k] for k in ("format", "format_version", "version", "obs_mode", "hidden",
                                   "critic_dim", "shared", "law")}
    for part in ("actor", "critic"):
        for name, t in ckpt[part].items():
            if not isinstance(t, torch.Tensor):
                raise PolicyError(f"checkpoint {part}.{name} is not a tensor")
            if not bool(torch.isfinite(t).all()):
                raise PolicyError(f"checkpoint {part}.{name} has non-finite values")
    if state_hash(ckpt["actor"], ckpt["critic"], header) != ckpt["sha256"]:
        raise PolicyError("checkpoint hash mismatch: the file is corrupt or was edited")
    try:
        law_p = LawParams.from_dict(ckpt["law"])
    except (KeyError, TypeError, ValueError) as exc:
        raise PolicyError(f"checkpoint law parameters malformed: {exc}") from exc
    if expected_law is not None:
        check_law(law_p, expected_law, strict)
    actor, critic = build(ckpt["obs_mode"], ckpt["hidden"], ckpt["critic_dim"], ckpt["shared"])
    _load_strict(actor, ckpt["actor"], "actor")
    if ckpt["critic"]:
        state = dict(ckpt["critic"])
        if ckpt["shared"]:
            state.update({f"trunk.{k}": v for k, v in actor.trunk.state_dict().items()})
        _load_strict(critic, state, "critic")
    actor.version = int(ckpt["version"])
    return actor, critic, law_p


def _load_strict(module: nn.Module, state: dict, what: str) -> None:
    own = module.state_dict()
    if set(own) != set(state):
        raise PolicyError(f"checkpoint {what} parameters {sorted(state)} != expected {sorted(own)}")
    for k, v in own.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise PolicyError(f"checkpoint {what}.{k} has shape {tuple(state[k].shape)}, "
                              f"expected {tuple(v.shape)}")
    module.load_state_dict(state)


def load_checkpoint(path, expected_law: LawParams | None = None, strict: bool = True):
    """Load and validate ``path``: returns ``(actor, critic, law_params, ckpt)``."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise PolicyError(f"cannot read policy checkpoint {path}: {exc}") from exc
    actor, critic, law_p = validate_checkpoint(ckpt, expected_law, strict)
    return actor, critic, law_p, ckpt


def params_to_list(module: nn.Module) -> list[dict]:
    """Parameters as ``[{"name", "shape", "values"}]`` (plain Python, no bytes)."""
    return [{"name": k, "shape": list(v.shape), "values": [float(x) for x in v.flatten().tolist()]}
            for k, v in module.state_dict().items()]


def params_from_list(module: nn.Module, records: list[dict]) -> None:
    """Load records of :func:`params_to_list` into ``module`` after checking names, shapes, values."""
    own = module.state_dict()
    try:
        state = {r["name"]: (tuple(r["shape"]), r["values"]) for r in records}
    except (KeyError, TypeError) as exc:
        raise PolicyError(f"malformed parameter records: {exc}") from exc
    if set(state) != set(own):
        raise PolicyError(f"parameter names {sorted(state)} != expected {sorted(own)}")
    new = {}
    for k, (shape, values) in state.items():
        if shape != tuple(own[k].shape) or len(values) != math.prod(shape):
            raise PolicyError(f"parameter {k}: shape {shape} / {len(values)} values, "
                              f"expected {tuple(own[k].shape)}")
        t = torch.tensor(values, dtype=own[k].dtype).reshape(shape)
        if not bool(torch.isfinite(t).all()):
            raise PolicyError(f"parameter {k} has non-finite values")
        new[k] = t
    module.load_state_dict(new)
