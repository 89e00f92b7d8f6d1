"""The mode policy: one of three full-rate actions of eq. 29, chosen by linear scores.

Each *mode* is a task's full-rate action of the law (eq. 29: the rates of ``(w̆1, w̆2, w̆3, f_d)``
at their bounds): IK ``(1, -1, -1, -1)``, AC ``(-1, 1, -1, -1)``, FC ``(-1, -1, 1, 1)``.  The
policy scores the three from the actor features f (:func:`services.agents.law.actor_features`)
with one linear map of their score inputs φ(f), ``scores = W φ(f) + b`` (``W`` 3 × F, ``b`` 3),
and acts with the best-scored mode; a tie goes to the first (all zeros: always IK).  φ takes the
square root of the three normalized inputs of eq. 26 (the law state or the axis's kind pass as they
are): a contact that IK's spring alone presses with 1 N is s̃_env = 0.05, which a linear boundary
separates from free motion (0) only with a large weight on it, a region that a search from zero
rarely samples; its square root, 0.22, is in reach (measured: seeds 0 and 1 of the search learned
FC in contact with φ, neither did without it; docs/training.md).  The law is unchanged: a mode's action is an
ordinary rate in [-1, 1]⁴ that the integrators clip at their bounds.  A full-rate action crosses
the integrators' clip (±σ_w/2) in one second, where a small rate would sit at it: the return is no
longer flat around always-IK, and a search from the reward alone finds its way
(:mod:`training.search`).

Stored like any policy (:mod:`services.agents.policy_format`, header ``kind: "modes"``, the actor
``scores.weight`` and ``scores.bias``), run torch-free by the agents, and given over the bus like
the trained actor (:meth:`ModePolicy.with_records`).
"""

from __future__ import annotations

import numpy as np

from services.agents.law import OBS_MODES
from services.agents.policy_format import PolicyError, arrays_from_records, as_float64, check_shapes

KIND = "modes"
MODE_NAMES = ("IK", "AC", "FC")
MODE_ACTIONS = np.array([[1.0, -1.0, -1.0, -1.0],     # IK: w1 up, f_d released
                         [-1.0, 1.0, -1.0, -1.0],     # AC: w2 up, f_d released
                         [-1.0, -1.0, 1.0, 1.0]])     # FC: w3 up, f_d up


def score_inputs(features) -> np.ndarray:
    """φ: the square roots of s̃ = (s̃_e, s̃_env, s̃_ope), the rest of the features unchanged."""
    f = np.asarray(features).astype(np.float64)  # a copy (features may be a torch tensor)
    f[..., :3] = np.sqrt(np.clip(f[..., :3], 0.0, None))
    return f


def mode_shapes(obs_mode: str) -> dict[str, tuple[int, ...]]:
    """The mode policy's parameter names and shapes."""
    return {"scores.weight": (len(MODE_NAMES), OBS_MODES[obs_mode]), "scores.bias": (len(MODE_NAMES),)}


def n_parameters(obs_mode: str) -> int:
    return sum(int(np.prod(s)) for s in mode_shapes(obs_mode).values())


class ModePolicy:
    """``act(features [..., F])`` → the chosen mode's action ``[..., 4]`` (float64)."""

    kind = KIND

    def __init__(self, obs_mode: str, weight, bias, version: int = 0):
        if obs_mode not in OBS_MODES:
            raise PolicyError(f"obs_mode {obs_mode!r} is not one of {sorted(OBS_MODES)}")
        self.obs_mode, self.version = obs_mode, int(version)
        state = {"scores.weight": as_float64(weight), "scores.bias": as_float64(bias)}
        check_shapes(mode_shapes(obs_mode), state, "mode policy")
        if not all(np.isfinite(v).all() for v in state.values()):
            raise PolicyError("mode policy parameters are not finite")
        self.weight, self.bias = state["scores.weight"], state["scores.bias"]

    @classmethod
    def from_vector(cls, theta, obs_mode: str = "law", version: int = 0) -> ModePolicy:
        """From the flat parameters of the search: ``W`` row by row, then ``b``."""
        theta = np.asarray(theta, dtype=np.float64)
        rows, cols = mode_shapes(obs_mode)["scores.weight"]
        if theta.shape != (rows * cols + rows,):
            raise PolicyError(f"a mode policy on {obs_mode!r} features has {rows * cols + rows} "
                              f"parameters, not {theta.shape}")
        return cls(obs_mode, theta[:rows * cols].reshape(rows, cols), theta[rows * cols:], version)

    def vector(self) -> np.ndarray:
        return np.concatenate([self.weight.ravel(), self.bias])

    def scores(self, features) -> np.ndarray:
        return score_inputs(features) @ self.weight.T + self.bias

    def modes(self, features) -> np.ndarray:
        """The index of the chosen mode (0 IK, 1 AC, 2 FC) per row of features."""
        return np.argmax(self.scores(features), axis=-1)

    def act(self, features) -> np.ndarray:
        return MODE_ACTIONS[self.modes(features)]

    def state_dict(self) -> dict[str, np.ndarray]:
        return {"scores.weight": self.weight.copy(), "scores.bias": self.bias.copy()}

    def with_records(self, records: list[dict], version: int) -> ModePolicy:
        """A new mode policy with the parameters of ``records`` (PolicyError if refused)."""
        state = arrays_from_records(records, mode_shapes(self.obs_mode))
        return ModePolicy(self.obs_mode, state["scores.weight"], state["scores.bias"], version)


def batched_modes(thetas, features, obs_mode: str = "law") -> np.ndarray:
    """The modes of many mode policies at once: ``thetas [N, P]`` (flat, as :meth:`from_vector`)
    each acting on its own row of ``features [N, F]``; the search's inner loop."""
    rows, cols = mode_shapes(obs_mode)["scores.weight"]
    thetas = np.asarray(thetas, dtype=np.float64)
    w = thetas[:, :rows * cols].reshape(-1, rows, cols)
    scores = np.einsum("nkf,nf->nk", w, score_inputs(features)) + thetas[:, rows * cols:]
    return np.argmax(scores, axis=-1)


def mode_checkpoint(policy: ModePolicy, law, version: int = 1, meta: dict | None = None) -> dict:
    """The checkpoint of a mode policy (:mod:`services.agents.policy_format`, ``kind: "modes"``)."""
    from services.agents.policy_format import build_checkpoint

    return build_checkpoint(policy.state_dict(), {}, law, version=version, obs_mode=policy.obs_mode,
                            hidden=[], critic_dim=None, shared=False, meta=meta, kind=KIND)


def save_mode_policy(path, policy: ModePolicy, law, version: int = 1, meta: dict | None = None) -> dict:
    """Write the mode policy to ``path`` (``.npz``, the agents' runtime format)."""
    from pathlib import Path

    from services.agents.policy_format import write_export

    if Path(path).suffix != ".npz":
        raise PolicyError(f"{path}: a mode policy is written as a runtime export (.npz)")
    ckpt = mode_checkpoint(policy, law, version, meta)
    write_export(path, ckpt)
    return ckpt
