"""Training mode of a live agent (``a3cqp agent --axis X --mode train``): sample, act, record.

The agent service (:class:`services.agents.node.AgentNode`) runs it as its ``training`` worker:
``a3cqp agent --mode train`` starts :func:`main` here, which builds the torch actor and a
:class:`TrainingMode` and hands them to the node, so that the agent service itself never imports
the trainer.

At run time an agent acts with the mean of its policy; in training mode it
*samples* its action from the trainer's distribution, acts with it through the shared law and
publishes its transitions as ``RolloutSegment`` s on ``train/rollouts/agent-<axis>``, so that the
policy trained on the point mass (eq. 35) can be fine-tuned with A2C on the full 3-D system
(``a3cqp train --rollouts zenoh --workers 6``, :mod:`training.distributed`).

One 100 Hz tick ``t`` (:meth:`TrainingMode.tick`), in the order of the point-mass environment:

1. ``s̃_t`` = eq. 26 of the observation; actor features ``o_t`` (:func:`law.actor_features`, the
   integrators before this tick's action) and critic features ``c_t`` (:func:`critic_features`);
2. the pending transition ``t-1`` gets its eq. 30 reward ``r_{t-1} = law.reward(s̃_t, f_d,t)``: an
   action is scored on the state it led to, as in :meth:`training.pointmass.PointMassBatch.step`
   (on the 3-D system the controller applies an answer one agent period later (lockstep),
   so ``s̃_t`` shows little of ``a_{t-1}`` yet: that delay is left to the returns, nothing shifted);
3. ``a_t ~ π(·|o_t)`` (:class:`Sampler`), integrated by eq. 27-29 (:meth:`AxisAdapter.apply`, which
   clips to [-1, 1]; the segment keeps the raw draw, as a TorchRL rollout does).

A segment is ``n_steps`` transitions (the trainer preset's ``n_steps``, which the agent gets from
``--preset``, as ``a3cqp rollout-worker`` does), i.e. ``n_steps + 1`` observations, ``N = 1``
environment, in the tensor layout of :func:`training.distributed.encode_segment` (which encodes it).
It is stamped with the version of the actor that drew every one of its actions and the trainer's
round (``PolicyParameters.stamp.step``).  Bookkeeping (:class:`SegmentBuilder`):

- before the first ``train/policy`` the agent samples with its checkpoint but records nothing (there
  is no round to stamp); each new version starts a fresh segment (a partial one is dropped:
  the trainer would drop it as stale anyway);
- the trainer takes one segment per worker and round, so once its segment is out the agent keeps
  sampling with the same policy without recording, until the next version arrives;
- an episode change (``AgentObservation.episode``) or a gap in the observations (more than
  ``agents.stale_after_ticks`` ticks: a transition must be one agent period) drops the partial
  segment and starts a fresh one at the next tick, same version and round.  A segment has no
  reset inside (:mod:`training.distributed`), and the real system has no terminal state (an episode
  change is a reset by the simulator or the job: a truncation), so ``done`` and ``terminated``
  are always 0 and the last observation bootstraps the return.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import NamedTuple

import torch
from tensordict import TensorDict

from services.agents import law
from services.agents.law import AdapterOutput, AxisAdapter, torch_backend
from services.agents.node import TRANSLATIONAL, AgentNode, load_agent_policy
from services.agents.policy import load_checkpoint
from services.common.bus import Bus
from services.common.keys import AXES
from services.common.lifecycle import stop_on_signals
from training.distributed import encode_segment, segment_dims
from training.pointmass import CRITIC_EXTRA, DTYPE
from training.trainer import PRESETS, actor_module

log = logging.getLogger("a3cqp.agent")

# The point mass's velocity scale of its privileged critic input (0.5 m/s for ē_x = 0.1 m,
# training.pointmass.PointMassBatch.critic_obs), per unit of the axis's error bound.
VELOCITY_SCALE_PER_E = 5.0
SIGNED_ERROR, VELOCITY = 3, 4       # columns of CRITIC_EXTRA that the 3-D system can provide


class Sampler:
    """``a ~ π(·|o)``: the distribution of the trainer's stochastic actor.

    The distribution class and its arguments are those of :func:`training.trainer.actor_module`
    (an ``IndependentNormal`` of the actor's ``(loc, scale)``), drawn as TorchRL's ``RANDOM``
    exploration draws (``rsample``), without the TensorDict plumbing (≈ 65 µs a tick instead of
    300 µs): for one seed, the same draws as the trainer's module (tested).
    """

    def __init__(self, actor):
        prob = actor_module(actor).module[-1]
        self.actor = actor
        self.dist_class, self.dist_kwargs = prob.distribution_class, dict(prob.distribution_kwargs)

    def __call__(self, features) -> torch.Tensor:
        with torch.no_grad():
            loc, scale = self.actor(torch.as_tensor(features))
            dist = self.dist_class(loc, scale, **self.dist_kwargs)
            return (dist.rsample() if dist.has_rsample else dist.sample()).to(DTYPE)


def critic_features(s, w_breve, fd, e_x: float, xdot: float, p: law.LawParams,
                    base: torch.Tensor | None = None) -> torch.Tensor:
    """The critic's input ``[7 + CRITIC_EXTRA]`` as far as the 3-D system can honestly give it.

    The first 7 are the actor's "law" features (``s̃``, ``w``, ``f_d/f̄_d``), as in the point mass.
    Of the point mass's privileged extras (:meth:`training.pointmass.PointMassBatch.critic_obs`) the
    agent knows two from its observation: the signed error ``e_x/ē_x`` and the velocity ``ẋ`` (both
    clipped to ±3, the velocity scaled as the point mass's 0.5 m/s per 0.1 m of ``ē_x``).  The
    others do not exist on the real system and are 0: the scenario type one-hot (free / contact /
    operator), the distance to the wall, the hand flag, the segment phase and the episode progress.
    The critic is used in training only; the deployed actor never sees these inputs.  ``base``:
    the "law" features when already computed (the actor's own, for an actor on "law").
    """
    if base is None:
        base = law.actor_features(s, w_breve, fd, p, "law")
    extra = [0.0] * CRITIC_EXTRA
    extra[SIGNED_ERROR] = min(3.0, max(-3.0, float(e_x) / p.e_max))
    extra[VELOCITY] = min(3.0, max(-3.0, float(xdot) / (VELOCITY_SCALE_PER_E * p.e_max)))
    return torch.cat([base, torch.tensor(extra, dtype=DTYPE)])


class Segment(NamedTuple):
    """``n_steps`` transitions of one agent: ``observation [T+1, F]``, ``critic_obs [T+1, C]``,
    ``action [T, 4]``, ``reward [T]``, from policy ``version`` in the trainer's ``round``."""

    version: int
    round: int
    observation: torch.Tensor
    critic_obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor

    def rollout(self) -> TensorDict:
        """As a TorchRL rollout ``[1, T]`` (no reset inside, never done)."""
        T = self.action.shape[0]
        obs, cobs = self.observation.unsqueeze(0), self.critic_obs.unsqueeze(0)
        flag = torch.zeros(1, T, 1, dtype=torch.bool)
        nxt = TensorDict({"observation": obs[:, 1:], "critic_obs": cobs[:, 1:],
                          "reward": self.reward.reshape(1, T, 1), "done": flag,
                          "terminated": flag.clone(), "truncated": flag.clone()}, batch_size=[1, T])
        return TensorDict({"observation": obs[:, :-1], "critic_obs": cobs[:, :-1],
                           "action": self.action.unsqueeze(0), "next": nxt}, batch_size=[1, T])

    def encode(self, worker: str):
        """The ``RolloutSegment`` of :func:`training.distributed.encode_segment`."""
        return encode_segment(self.rollout(), worker, self.version, self.round)


class SegmentBuilder:
    """The transitions of one policy version and round; see the module docstring."""

    def __init__(self, n_steps: int):
        if n_steps < 1:
            raise ValueError(f"n_steps must be at least 1, got {n_steps}")
        self.n_steps = int(n_steps)
        self.version: int | None = None
        self.round: int | None = None
        self.complete = False
        self._clear()

    def _clear(self) -> None:
        self.obs: list[torch.Tensor] = []
        self.critic: list[torch.Tensor] = []
        self.actions: list[torch.Tensor] = []
        self.rewards: list[float] = []

    @property
    def recording(self) -> bool:
        return self.version is not None and not self.complete

    def start(self, version: int, round_: int) -> int:
        """A new policy: a fresh segment; returns the actions of a partial one dropped."""
        dropped = self.drop()
        self.version, self.round, self.complete = int(version), int(round_), False
        return dropped

    def drop(self) -> int:
        """Forget the partial segment (the next observation starts a fresh one): its actions drawn."""
        n = len(self.actions) if self.recording else 0
        self._clear()
        return n

    def observe(self, obs: torch.Tensor, critic: torch.Tensor, reward: float) -> Segment | None:
        """Observation ``t``; ``reward`` completes transition ``t-1`` (if any).  The full segment
        when this was its last observation."""
        if not self.recording:
            return None
        if len(self.actions) > len(self.rewards):
            self.rewards.append(float(reward))
        self.obs.append(obs)
        self.critic.append(critic)
        if len(self.actions) < self.n_steps:
            return None
        seg = Segment(self.version, self.round, torch.stack(self.obs), torch.stack(self.critic),
                      torch.stack(self.actions), torch.tensor(self.rewards, dtype=DTYPE))
        self.complete = True
        self._clear()
        return seg

    def act(self, action: torch.Tensor) -> None:
        """Action ``t``, drawn after :meth:`observe` of observation ``t``."""
        if self.recording:
            self.actions.append(action.detach().to(DTYPE).reshape(-1))


class TrainingMode:
    """One agent in training mode: its law (an :class:`AxisAdapter`), sampler and segments; the
    agent node's run in ``train`` mode (the methods of :class:`services.agents.node.Acting`)."""

    publishes_segments = True

    def __init__(self, cfg, axis: str, actor, n_steps: int):
        self.adapter = AxisAdapter(cfg, axis, actor, xp=torch_backend())
        self.dims = segment_dims(self.adapter.obs_mode)
        self.sampler = Sampler(actor)
        self.builder = SegmentBuilder(n_steps)

    @property
    def version(self) -> int | None:
        """The trainer's policy version in use (``None`` before the first one)."""
        return self.builder.version

    def policy_floor(self) -> int:
        """The trainer's versions: the first is taken whatever its number, then only newer ones."""
        return self.version or 0

    def swap(self, actor, round_: int, counters) -> bool:
        """Hot-swap to the trainer's ``actor`` for ``round_`` unless a newer one is in use (False):
        the integrators carry on, a fresh segment starts (a partial one is dropped, counted)."""
        if actor.version <= (self.version or 0):
            return False
        self.adapter = self.adapter.with_policy(actor)
        self.sampler = Sampler(actor)
        if self.builder.start(actor.version, round_):
            counters.add("segments_dropped/policy")
        return True

    def reset(self, why: str, counters) -> None:
        """A new episode (``why``: "episode", "resync"): the law's initial state; the partial
        segment is dropped (counted as ``segments_dropped/<why>``)."""
        self.adapter.reset()
        self._drop(why, counters)

    def gap(self, counters) -> None:
        """Observations were missed: the partial segment is no longer a trajectory, dropped."""
        self._drop("gap", counters)

    def _drop(self, why: str, counters) -> None:
        if self.builder.drop():
            counters.add(f"segments_dropped/{why}")

    def tick(self, e_x: float, f_env: float, f_ope: float, xdot: float = 0.0
             ) -> tuple[AdapterOutput, Segment | None]:
        """One 100 Hz tick from this axis's signed observation: the output, and the segment it
        completed (at most one every ``n_steps`` ticks)."""
        ad, p = self.adapter, self.adapter.params
        s = law.normalize(e_x, f_env, f_ope, p)
        ad.last_s = s
        obs = ad.features(s)
        segment = None
        if self.builder.recording:
            critic = critic_features(s, ad.w_breve, ad.fd, e_x, xdot, p,
                                     obs if ad.obs_mode == "law" else None)
            segment = self.builder.observe(obs, critic, float(law.reward(s, ad.fd, p)))
        action = self.sampler(obs)
        out = ad.apply(action)
        self.builder.act(action)
        return out, segment


def train_preset_steps(name: str, actor, path: Path) -> int:
    """The preset's ``n_steps`` after checking that its actor is this policy's (0: refused)."""
    preset = PRESETS.get(name)
    if preset is None:
        print(f"a3cqp agent: unknown --preset {name!r}; known: {sorted(PRESETS)}", flush=True)
        return 0
    if preset.obs_mode != actor.obs_mode or tuple(preset.hidden) != tuple(actor.hidden):
        print(f"a3cqp agent: preset {name!r} trains an actor on {preset.obs_mode!r} features with "
              f"hidden {tuple(preset.hidden)}, the policy {path.name} is {actor.obs_mode!r} with "
              f"hidden {tuple(actor.hidden)}", flush=True)
        return 0
    return preset.n_steps


def load_training_actor(path: Path, law_params, axis: str):
    """The torch actor, which samples from the trainer's distribution (raises PolicyError /
    FileNotFoundError)."""
    torch.set_num_threads(1)
    actor = load_checkpoint(path, law_params, axis in TRANSLATIONAL)[0]
    actor.eval()
    return actor


def main(args) -> int:
    """``a3cqp agent --mode train`` (the command line's flags: :func:`services.agents.node.add_arguments`)."""
    loaded = load_agent_policy(args, load_training_actor, "train_policy")
    if loaded is None:
        return 2
    cfg, law_params, path, actor = loaded
    n_steps = train_preset_steps(args.preset, actor, path)
    if not n_steps:
        return 2
    torch.manual_seed(args.seed * len(AXES) + AXES.index(args.axis))
    stop = stop_on_signals()
    worker = f"agent-{args.axis}"
    with Bus(worker, cfg, announce=False) as bus:
        training = TrainingMode(cfg, args.axis, actor, n_steps)
        AgentNode(cfg, bus, args.axis, actor, law_params, "train", training)
        bus.announce()
        log.info("agent %s: training mode, policy %s (version %d), segments of %d steps (preset %s) on %s",
                 args.axis, path.name, getattr(actor, "version", 0), n_steps, args.preset,
                 bus.keys.rollouts(worker))
        stop.wait()
    # Everything is closed.  With tensordict / torchrl imported, the interpreter's own teardown
    # takes seconds (3-7 s measured on 2 busy cores), past the stop timeouts of the launcher
    # and the tests: flush and leave without it.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
