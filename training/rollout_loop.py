"""Rollouts of the batched point mass (:class:`training.env.PointMassEnv`) in one loop over tensors.

:func:`collect` gives what ``env.rollout(n_steps, policy, start, auto_reset=False,
break_when_any_done=False)`` gives (the same keys, shapes, dtypes and values, an episode that ends
inside the rollout reset as TorchRL resets it) without TorchRL's per-step TensorDict work (a
TensorDict per step, ``step_mdp``, key and spec checks: about half of a rollout's time on 64
environments): the policy maps plain tensors to plain tensors, the steps' tensors are stacked
into ``[N, T, ...]`` ones at the end and one TensorDict is built around them.

Policies: :func:`explore` (the actor's Gaussian exploration, drawing the random numbers that
``ProbabilisticActor`` draws under ``ExplorationType.RANDOM``), :func:`tensordict_policy` (any
TensorDict module, e.g. a ``ProbabilisticActor``, at its per-step cost) or any function
``state -> {"action": ..., ...}``; a policy's optional ``finish(fields) -> {key: tensor}`` adds
keys computed once from the rollout's stacked ``[N, T, ...]`` root fields.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

OBS_KEYS = ("observation", "critic_obs", "s", "kind")
DONE_KEYS = ("done", "terminated", "truncated")
STATE_KEYS = OBS_KEYS + DONE_KEYS       # what a step starts from (``step_mdp`` of the last one)
_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))                     # as Normal.log_prob forms it


def explore(actor):
    """Gaussian exploration with ``actor`` (:class:`~services.agents.policy.Actor`): ``loc``,
    ``scale``, ``action`` and ``action_log_prob`` as ``ProbabilisticActor(..., IndependentNormal,
    return_log_prob=True)`` writes them in ``ExplorationType.RANDOM``: a reparameterized draw of
    ``IndependentNormal(loc, scale)`` per step (the same random numbers, the same bits), the
    distribution's formulas written out instead of a distribution object per step, and the
    log-probabilities of the whole rollout at once (:func:`gaussian_log_prob`, its ``finish``)."""
    def act(obs: dict) -> dict:
        loc, scale = actor(obs["observation"])
        action = loc + torch.empty_like(loc).normal_() * scale          # Normal.rsample
        return {"loc": loc, "scale": scale, "action": action}
    act.finish = gaussian_log_prob
    return act


def gaussian_log_prob(fields: dict) -> dict:
    """``action_log_prob`` of ``action`` under ``IndependentNormal(loc, scale)``, as
    ``Normal.log_prob`` forms it, summed over the action's dimensions."""
    loc, scale, action = fields["loc"], fields["scale"], fields["action"]
    log_prob = -((action - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
    return {"action_log_prob": log_prob.sum(-1)}


def tensordict_policy(module, batch_size):
    """A TensorDict module (reads and writes a TensorDict of ``batch_size``) as a tensor policy."""
    def act(obs: dict) -> dict:
        td = module(TensorDict(dict(obs), batch_size=batch_size))
        return {k: td.get(k) for k in td.keys() if k not in obs}
    return act


def _stacked(steps: list[dict]) -> dict:
    """``[{key: [N, ...]}] * T`` as ``{key: [N, T, ...]}``."""
    return {k: torch.stack([step[k] for step in steps], dim=1) for k in steps[0]}


@torch.no_grad()
def collect(env, policy, n_steps: int, start) -> tuple[TensorDict, TensorDict]:
    """``n_steps`` agent steps of ``env`` from ``start`` (the state keys :data:`STATE_KEYS`, e.g.
    ``env.reset()``), acting with ``policy(state) -> {"action": ..., ...}`` (``[N, ...]`` tensors).

    Returns ``(rollout, last)``: the rollout ``[N, n_steps]`` in the layout of ``EnvBase.rollout``
    (root: the state and the policy's outputs; ``next``: the step's observation, ``reward`` and done
    keys) and the state after its last step (its ``next`` state keys, not reset).  The tensors of a
    step are new ones (the environment never writes into them), so they are kept as they come and
    stacked once at the end."""
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1, got {n_steps}")
    state = {k: start[k] for k in STATE_KEYS}
    roots, nexts = [], []
    for t in range(n_steps):
        out = policy(state)
        step = env.step_tensors(out["action"])
        roots.append({**state, **out})
        nexts.append(step)
        state = {k: step[k] for k in STATE_KEYS}
        if t < n_steps - 1 and bool(step["done"].any()):     # as TorchRL's step_and_maybe_reset
            reset = env.reset()
            state = {k: reset[k] for k in STATE_KEYS}
    fields = _stacked(roots)
    finish = getattr(policy, "finish", None)
    if finish is not None:
        fields.update(finish(fields))
    batch = [env.num_envs, n_steps]
    rollout = TensorDict({**fields, "next": TensorDict(_stacked(nexts), batch_size=batch)}, batch_size=batch)
    return rollout, TensorDict(state, batch_size=env.batch_size)
