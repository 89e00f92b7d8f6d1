"""The adaptation policy in torch: a small actor-critic, and its checkpoints (shared with the trainer).

- :class:`Actor` — what is trained: actor features (see :func:`services.agents.law.actor_features`)
  → Gaussian with mean ``tanh(MLP)`` ∈ (-1, 1)⁴ and a state-independent std; at run time the mean
  (which the agents compute without torch: :mod:`services.agents.runtime_policy`).
- :class:`Critic` — ``V``: on the actor's features, sharing the actor's trunk as in the paper
  (``shared=True``), or on privileged training-only inputs (``critic_dim`` > actor's; never deployed).
- Checkpoint: the format of :mod:`services.agents.policy_format`; :func:`save_checkpoint` writes the
  ``.pt`` and its runtime export (``.npz``, same stem); :func:`load_checkpoint` reads either and
  validates it (format, shapes, finite values, hash, law parameters), raising :class:`PolicyError`
  with a clear message.
- :func:`params_to_list` / :func:`params_from_list` — the actor's parameters as plain
  ``{"name", "shape", "values"}`` records (for the bus).
"""

from __future__ import annotations

import copy
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from services.agents.law import OBS_MODES, LawParams
from services.agents.policy_format import (
    N_ACTIONS,
    PolicyError,
    arrays_from_records,
    build_checkpoint,
    check_shapes,
    read_export,
    records_of,
    validate_contents,
    write_export,
)


def _mlp(n_in: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers, last = [], n_in
    for h in hidden:
        layers += [nn.Linear(last, h), nn.Tanh()]
        last = h
    return nn.Sequential(*layers)


def _linear(layer: nn.Linear, h: torch.Tensor) -> torch.Tensor:
    return F.linear(h, layer.weight, layer.bias)


def _trunk(trunk: nn.Sequential, h: torch.Tensor) -> torch.Tensor:
    """``trunk(h)`` of an :func:`_mlp` with the layers' own operations, not their module calls: the
    same result without the calls' overhead, which training pays at every rollout step."""
    for layer in trunk:
        h = _linear(layer, h) if isinstance(layer, nn.Linear) else torch.tanh(h)
    return h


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
        loc = torch.tanh(_linear(self.head, _trunk(self.trunk, obs.float())))
        scale = self.log_std.clamp(-5.0, 1.0).exp().expand_as(loc)
        return loc, scale

    @torch.no_grad()
    def act(self, features) -> torch.Tensor:
        """The deterministic action (the mean), float64, for evaluation and the training mode."""
        return self.forward(torch.as_tensor(features))[0].double()

    def with_records(self, records: list[dict], version: int) -> Actor:
        """A copy with the parameters of ``records`` (PolicyError if refused), numbered ``version``."""
        actor = copy.deepcopy(self)
        params_from_list(actor, records)
        actor.version = int(version)
        return actor



class Critic(nn.Module):
    """V(s): on its own inputs, or on the actor's trunk (shared layers, the paper's variant)."""

    def __init__(self, n_in: int, hidden=(64, 64), shared_trunk: nn.Module | None = None):
        super().__init__()
        self.shared = shared_trunk is not None
        self.trunk = shared_trunk if self.shared else _mlp(n_in, tuple(hidden))
        self.head = nn.Linear(tuple(hidden)[-1], 1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return _linear(self.head, _trunk(self.trunk, obs.float()))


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


def make_checkpoint(actor: Actor, critic: Critic | None, law_params: LawParams, version: int = 1,
                    meta: dict | None = None) -> dict:
    actor_state = _own_state(actor)
    shared = bool(critic is not None and critic.shared)
    critic_state = _own_state(critic, "trunk." if shared else None) if critic is not None else {}
    critic_dim = None if (critic is None or shared) else critic.trunk[0].in_features
    return build_checkpoint(actor_state, critic_state, law_params, version=version, obs_mode=actor.obs_mode,
                            hidden=actor.hidden, critic_dim=critic_dim, shared=shared, meta=meta)


def export_path(path) -> Path:
    """Where the runtime export of the checkpoint ``path`` lies: the same stem, ``.npz``."""
    return Path(path).with_suffix(".npz")


def save_checkpoint(path, actor, critic, law_params, version=1, meta=None) -> dict:
    """Write the ``.pt`` checkpoint ``path`` and its runtime export :func:`export_path`."""
    path = Path(path)
    if path.suffix == ".npz":
        raise PolicyError(f"{path}: give the checkpoint's .pt path; its .npz export is written next to it")
    ckpt = make_checkpoint(actor, critic, law_params, version, meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, path)
    write_export(export_path(path), ckpt)
    return ckpt


def validate_checkpoint(ckpt, expected_law: LawParams | None = None, strict: bool = True):
    """Check a loaded checkpoint dict and build its modules: returns ``(actor, critic, law)``."""
    law_p = validate_contents(ckpt, expected_law, strict)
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
    check_shapes({k: tuple(v.shape) for k, v in own.items()}, state, what)
    module.load_state_dict({k: torch.as_tensor(v, dtype=own[k].dtype) for k, v in state.items()})


def load_checkpoint(path, expected_law: LawParams | None = None, strict: bool = True):
    """Load and validate ``path`` (a ``.pt`` or its ``.npz`` export): ``(actor, critic, law, ckpt)``."""
    if Path(path).suffix == ".npz":
        ckpt = read_export(path)
    else:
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
    return records_of(module.state_dict())


def params_from_list(module: nn.Module, records: list[dict]) -> None:
    """Load records of :func:`params_to_list` into ``module`` after checking names, shapes, values."""
    own = module.state_dict()
    arrays = arrays_from_records(records, {k: tuple(v.shape) for k, v in own.items()})
    module.load_state_dict({k: torch.as_tensor(a, dtype=own[k].dtype) for k, a in arrays.items()})
