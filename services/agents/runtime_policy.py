"""The agents' policy at run time, on numpy: the trained actor's mean, with no torch in the process.

An agent only ever evaluates the actor's deterministic action ``tanh(head(trunk(features)))``
(:class:`services.agents.policy.Actor`: a tanh MLP); importing torch for that costs a restarted
agent 1-10 s (2 busy cores) of its 2 s to rejoin.  :class:`RuntimeActor` computes the
same network in float32 as torch does (equal to float32 rounding, 1e-5, tested) from the runtime export
(:func:`services.agents.policy_format.write_export`, the ``.npz`` written next to each ``.pt``),
validated like a checkpoint (format, hash, finite values, law, shapes).  A ``.pt`` is accepted
too, through torch (:func:`load_runtime_policy`).  Policies from the bus are swapped in with
:meth:`RuntimeActor.with_records`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from services.agents.law import OBS_MODES, LawParams
from services.agents.mode_policy import KIND, ModePolicy
from services.agents.policy_format import (
    N_ACTIONS,
    PolicyError,
    arrays_from_records,
    as_float64,
    check_shapes,
    read_export,
    validate_contents,
)


def actor_shapes(obs_mode: str, hidden) -> dict[str, tuple[int, ...]]:
    """The actor's parameter names and shapes, in torch's ``state_dict`` naming."""
    shapes, last = {}, OBS_MODES[obs_mode]
    for i, h in enumerate(hidden):      # trunk = [Linear, Tanh] * len(hidden)
        shapes[f"trunk.{2 * i}.weight"], shapes[f"trunk.{2 * i}.bias"] = (h, last), (h,)
        last = h
    shapes["head.weight"], shapes["head.bias"] = (N_ACTIONS, last), (N_ACTIONS,)
    shapes["log_std"] = (N_ACTIONS,)
    return shapes


class RuntimeActor:
    """The actor's mean action on numpy; ``act`` takes features ``[..., F]``, answers float64."""

    def __init__(self, obs_mode: str, hidden, state: dict, version: int = 0):
        if obs_mode not in OBS_MODES:
            raise PolicyError(f"obs_mode {obs_mode!r} is not one of {sorted(OBS_MODES)}")
        self.obs_mode, self.hidden, self.version = obs_mode, tuple(int(h) for h in hidden), int(version)
        shapes = actor_shapes(self.obs_mode, self.hidden)
        check_shapes(shapes, state, "actor")
        self._state = {k: as_float64(state[k]).astype(np.float32) for k in shapes}
        self._layers = [(self._state[f"trunk.{2 * i}.weight"], self._state[f"trunk.{2 * i}.bias"])
                        for i in range(len(self.hidden))]

    def state_dict(self) -> dict[str, np.ndarray]:
        return dict(self._state)

    def act(self, features) -> np.ndarray:
        """The deterministic action (the mean) ∈ (-1, 1)⁴, as float64."""
        x = np.asarray(features, dtype=np.float32)
        for w, b in self._layers:
            x = np.tanh(x @ w.T + b)
        return np.tanh(x @ self._state["head.weight"].T + self._state["head.bias"]).astype(np.float64)

    def with_records(self, records: list[dict], version: int) -> RuntimeActor:
        """A new actor of this shape with the parameters of ``records`` (PolicyError if refused)."""
        state = arrays_from_records(records, actor_shapes(self.obs_mode, self.hidden))
        return RuntimeActor(self.obs_mode, self.hidden, state, version)


def load_runtime_policy(path, expected_law: LawParams | None = None, strict: bool = True
                        ) -> tuple[RuntimeActor | ModePolicy, LawParams, dict]:
    """``(actor, law, checkpoint)`` from a runtime export (``.npz``: a trained actor or a mode
    policy) or, through torch, a ``.pt``."""
    path = Path(path)
    if path.suffix == ".pt":
        from services.agents.policy import load_checkpoint

        actor, _critic, law_p, ckpt = load_checkpoint(path, expected_law, strict)
        return RuntimeActor(actor.obs_mode, actor.hidden, actor.state_dict(), actor.version), law_p, ckpt
    ckpt = read_export(path)
    law_p = validate_contents(ckpt, expected_law, strict)
    if ckpt.get("kind") == KIND:
        actor = ckpt["actor"]
        return (ModePolicy(ckpt["obs_mode"], actor.get("scores.weight", np.zeros(0)),
                           actor.get("scores.bias", np.zeros(0)), ckpt["version"]), law_p, ckpt)
    if ckpt.get("kind") is not None:
        raise PolicyError(f"{path}: unknown policy kind {ckpt['kind']!r}")
    return RuntimeActor(ckpt["obs_mode"], ckpt["hidden"], ckpt["actor"], ckpt["version"]), law_p, ckpt
