"""TorchRL and Gymnasium faces of the batched point mass (:mod:`training.pointmass`).

- :class:`PointMassEnv` — a TorchRL ``EnvBase`` with ``batch_size=[N]``; keys ``observation``
  (actor features), ``critic_obs`` (privileged), ``s`` (eq. 26), ``action`` [N, 4], ``reward``
  [N, 1]; all N environments start and end their episodes together (``truncated`` at the horizon),
  so a reset is always a full reset.  Scenario seeds: ``seed_base + episode * N + i``.
- :class:`PointMassGym` — one environment as a ``gymnasium.Env``; ``reset(seed=S)`` replays the
  scenario of seed ``S``, bit for bit the same trajectory as env ``i`` of a batch given that seed.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from services.agents.law import OBS_MODES
from training.pointmass import CRITIC_EXTRA, DTYPE, PointMassBatch


class PointMassEnv(EnvBase):
    """N point masses of eq. 35 with the adaptation law, as one batched TorchRL environment."""

    def __init__(self, cfg, num_envs: int = 64, obs_mode: str = "law", seed_base: int = 0,
                 seeds_fn=None):
        super().__init__(batch_size=torch.Size([num_envs]), device="cpu")
        self.core = PointMassBatch(cfg, num_envs, obs_mode)
        self.num_envs, self.obs_mode = num_envs, obs_mode
        self.seed_base, self.episode = int(seed_base), 0
        self.seeds_fn = seeds_fn
        n, f = num_envs, OBS_MODES[obs_mode]
        self.critic_dim = OBS_MODES["law"] + CRITIC_EXTRA
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, f), dtype=DTYPE),
            critic_obs=Unbounded(shape=(n, self.critic_dim), dtype=DTYPE),
            s=Bounded(0.0, 1.0, shape=(n, 3), dtype=DTYPE),
            kind=Bounded(0.0, 1.0, shape=(n, 1), dtype=DTYPE), shape=(n,))
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, 4), dtype=DTYPE)
        self.reward_spec = Unbounded(shape=(n, 1), dtype=DTYPE)
        flag = Categorical(2, shape=(n, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(n,))

    def next_seeds(self) -> list[int]:
        if self.seeds_fn is not None:
            return list(self.seeds_fn(self.episode))
        start = self.seed_base + self.episode * self.num_envs
        return list(range(start, start + self.num_envs))

    def _obs(self) -> dict:
        actor, critic = self.core.observations()
        return {"observation": actor, "critic_obs": critic, "s": self.core.s.clone(),
                "kind": self.core.kind.unsqueeze(-1)}

    def _reset(self, tensordict=None, **kwargs):
        self.core.reset(self.next_seeds())
        self.episode += 1
        z = torch.zeros(self.num_envs, 1, dtype=torch.bool)
        return TensorDict({**self._obs(), "done": z, "terminated": z.clone(), "truncated": z.clone()},
                          batch_size=self.batch_size)

    def step_tensors(self, action) -> dict:
        """One agent step of all environments on plain tensors: the ``next`` entries of a TorchRL
        step (observation keys, ``reward``, done keys), without building a TensorDict."""
        r, done = self.core.step(action)
        d = torch.full((self.num_envs, 1), bool(done))
        return {**self._obs(), "reward": r.unsqueeze(-1), "done": d,
                "terminated": torch.zeros_like(d), "truncated": d.clone()}

    def _step(self, tensordict):
        return TensorDict(self.step_tensors(tensordict["action"]), batch_size=self.batch_size)

    def _set_seed(self, seed):
        self.seed_base, self.episode = int(seed or 0) * 1_000_003, 0
        return seed


class PointMassGym(gym.Env):
    """A single point mass (a batch of one underneath) as a Gymnasium environment, on the batched torch
    model itself (the plain numpy one for peers is :class:`training.numpy_env.PointMassNumpyEnv`)."""

    metadata = {"render_modes": []}

    def __init__(self, cfg, obs_mode: str = "law", seed_base: int = 0):
        self.core = PointMassBatch(cfg, 1, obs_mode)
        f = OBS_MODES[obs_mode]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (f,), np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float64)
        self.seed_base, self.episode = int(seed_base), 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        s = int(seed) if seed is not None else self.seed_base + self.episode
        self.episode += 1
        self.core.reset([s])
        return self.core.actor_obs()[0].numpy().copy(), {"scenario_seed": s}

    def step(self, action):
        a = torch.as_tensor(np.asarray(action, dtype=np.float64)).reshape(1, 4)
        r, done = self.core.step(a)
        obs = self.core.actor_obs()[0].numpy().copy()
        return obs, float(r[0]), False, bool(done), {"s": self.core.s[0].numpy().copy()}
