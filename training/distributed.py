"""Synchronous A2C over the bus (the paper's [22]): rollout segments in, versioned policies out.

Round ``r`` of :class:`ZenohTrainer`: publish the actor as ``PolicyParameters`` version ``v``
(``stamp.step = r``) on ``train/policy`` (re-published every ``republish_s`` while waiting, so a
late worker still gets it); wait until ``workers`` distinct workers have sent a
``RolloutSegment`` with ``policy_version == v`` and ``round == r`` on ``train/rollouts/<worker>``;
concatenate them along the environment axis and do one A2C update (:meth:`Trainer.a2c_update`).
The workers are ``a3cqp rollout-worker`` s (point masses) or live agents in training mode on the full
system (``a3cqp agent --mode train``, one environment each: :mod:`training.agent_worker`).

A segment is dropped and counted (``dropped/<kind>`` and ``rejected/<key>`` in the bus counters,
:attr:`ZenohTrainer.dropped`) when it is
- ``nonfinite`` / undecodable: refused by :mod:`services.common.codec` before it reaches us (the
  bus counts it under ``rejected/<key>`` only) or non-finite after decoding;
- ``malformed``: wrong tensor names, shapes, lengths, flags not 0/1 (checked first);
- ``stale``: produced by an older policy version; ``unexpected``: a newer version or another round;
- ``duplicate``: a second segment of one worker in one round; ``surplus``: more workers than needed.

Segment tensors (float32, row major; ``N`` environments, ``T = n_steps``): ``observation``
``[N, T+1, F]`` and ``critic_obs`` ``[N, T+1, C]`` (step ``t``'s next observation is entry ``t+1``:
no reset happens inside a segment), ``action`` ``[N, T, 4]``, ``reward``, ``done``,
``terminated`` ``[N, T]`` (raw eq. 30 rewards; the trainer applies the reward scale).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter

import numpy as np
import torch
from tensordict import TensorDict

from a3cqp.v1 import train_pb2
from services.agents.law import OBS_MODES
from services.agents.policy import N_ACTIONS
from services.agents.policy_bus import to_message
from training.pointmass import CRITIC_EXTRA

log = logging.getLogger("a3cqp.train")
SEGMENT_TENSORS = ("observation", "critic_obs", "action", "reward", "done", "terminated")
MAX_ENVS = 4096


class BadSegment(ValueError):
    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind


def _add(msg, name: str, t: torch.Tensor) -> None:
    t = t.detach().to(torch.float32).contiguous()
    msg.tensors.add(name=name, shape=list(t.shape), data=t.reshape(-1).tolist())


def encode_segment(ro: TensorDict, worker: str, version: int, round_: int) -> train_pb2.RolloutSegment:
    """A rollout ``[N, T]`` of :meth:`EnvBase.rollout` (no reset inside) as a ``RolloutSegment``."""
    msg = train_pb2.RolloutSegment(worker=worker, policy_version=int(version), round=int(round_))
    msg.stamp.wall_time = time.time()
    for key in ("observation", "critic_obs"):
        _add(msg, key, torch.cat([ro[key], ro["next", key][:, -1:]], dim=1))
    _add(msg, "action", ro["action"])
    for key in ("reward", "done", "terminated"):
        _add(msg, key, ro["next", key][..., 0])
    return msg


def segment_dims(obs_mode: str) -> tuple[int, int]:
    """``(F, C)``: actor and critic feature sizes of the point-mass environment."""
    return OBS_MODES[obs_mode], OBS_MODES["law"] + CRITIC_EXTRA


def decode_segment(msg: train_pb2.RolloutSegment, n_steps: int, obs_dim: int, critic_dim: int) -> TensorDict:
    """The segment as a rollout TensorDict ``[N, T]``, or :class:`BadSegment`."""
    tensors = {t.name: t for t in msg.tensors}
    if len(msg.tensors) != len(SEGMENT_TENSORS) or set(tensors) != set(SEGMENT_TENSORS):
        raise BadSegment("malformed", f"tensors {sorted(tensors)}, expected {sorted(SEGMENT_TENSORS)}")
    shapes = {name: tuple(t.shape) for name, t in tensors.items()}
    n = shapes["reward"][0] if len(shapes["reward"]) == 2 else -1
    T = n_steps
    expected = {"observation": (n, T + 1, obs_dim), "critic_obs": (n, T + 1, critic_dim),
                "action": (n, T, N_ACTIONS), "reward": (n, T), "done": (n, T), "terminated": (n, T)}
    if not 1 <= n <= MAX_ENVS or shapes != expected:
        raise BadSegment("malformed", f"shapes {shapes}, expected {expected}")
    arrays = {}
    for name, t in tensors.items():
        if len(t.data) != math.prod(shapes[name]):
            raise BadSegment("malformed", f"{name}: {len(t.data)} values for shape {shapes[name]}")
        arrays[name] = np.fromiter(t.data, dtype=np.float32, count=len(t.data)).reshape(shapes[name])
    for name in ("done", "terminated"):
        if not np.isin(arrays[name], (0.0, 1.0)).all():
            raise BadSegment("malformed", f"{name} flags are not 0/1")
    for name, a in arrays.items():
        if not np.isfinite(a).all():
            raise BadSegment("nonfinite", f"{name} has non-finite values")
    t64 = {k: torch.from_numpy(v).to(torch.float64) for k, v in arrays.items()}
    done, term = t64["done"].bool().unsqueeze(-1), t64["terminated"].bool().unsqueeze(-1)
    obs, cobs = t64["observation"], t64["critic_obs"]
    nxt = TensorDict({"observation": obs[:, 1:], "critic_obs": cobs[:, 1:],
                      "reward": t64["reward"].unsqueeze(-1), "done": done, "terminated": term,
                      "truncated": done & ~term}, batch_size=[n, T])
    z = torch.zeros(n, T, 1, dtype=torch.bool)
    return TensorDict({"observation": obs[:, :-1], "critic_obs": cobs[:, :-1], "action": t64["action"],
                       "done": z, "terminated": z.clone(), "truncated": z.clone(), "next": nxt},
                      batch_size=[n, T])


class RoundTimeout(RuntimeError):
    pass


class ZenohTrainer:
    """Drives a :class:`~training.trainer.Trainer` with rollouts gathered from bus workers."""

    def __init__(self, trainer, bus, workers: int, round_timeout: float = 60.0,
                 republish_s: float = 0.5, first_version: int = 1):
        self.tr, self.bus, self.workers = trainer, bus, int(workers)
        self.round_timeout, self.republish_s = float(round_timeout), float(republish_s)
        self.obs_dim, self.critic_dim = segment_dims(trainer.pre.obs_mode)
        self.version, self.round = int(first_version) - 1, 0
        self.cond = threading.Condition()
        self.pending: dict[str, TensorDict] = {}
        self.dropped: Counter = Counter()
        self.segments: Counter = Counter()       # accepted segments per worker
        self.pub = bus.publisher(bus.keys.policy)
        self.rollout_prefix = bus.keys.rollouts("")
        bus.subscribe(bus.keys.rollouts("*"), train_pb2.RolloutSegment, self._on_segment)

    # ------------------------------------------------------------------ receiving
    def _drop(self, key: str, kind: str, reason: str) -> None:
        with self.cond:
            self.dropped[kind] += 1
        self.bus.counters.add(f"dropped/{kind}")
        self.bus.reject(key, f"segment dropped ({kind}): {reason}")

    def _on_segment(self, msg, key: str) -> None:
        try:
            td = decode_segment(msg, self.tr.pre.n_steps, self.obs_dim, self.critic_dim)
        except BadSegment as exc:
            self._drop(key, exc.kind, str(exc))
            return
        worker = msg.worker or key[len(self.rollout_prefix):]
        with self.cond:
            version, round_ = self.version, self.round
            if msg.policy_version != version or msg.round != round_:
                kind = "stale" if msg.policy_version < version else "unexpected"
                reason = f"policy {msg.policy_version} round {msg.round}, expected {version} round {round_}"
            elif worker in self.pending:
                kind, reason = "duplicate", f"second segment of {worker} in round {round_}"
            elif len(self.pending) >= self.workers:
                kind, reason = "surplus", f"round {round_} already has {self.workers} segments"
            else:
                self.pending[worker] = td
                self.segments[worker] += 1
                self.cond.notify_all()
                return
        self._drop(key, kind, reason)

    def codec_rejected(self) -> int:
        """Rollout samples refused by the codec (undecodable, non-finite) before our checks."""
        counts = self.bus.counters.snapshot()
        total = sum(v for k, v in counts.items() if k.startswith("rejected/" + self.rollout_prefix))
        return total - sum(self.dropped.values())

    # ------------------------------------------------------------------ rounds
    def publish(self) -> None:
        msg = to_message(self.tr.actor, self.version, self.tr.law)
        msg.stamp.step, msg.stamp.wall_time = self.round, time.time()
        self.pub.put(msg)

    def gather(self) -> TensorDict:
        """Publish the current actor as a new version and wait for this round's segments."""
        with self.cond:
            self.version += 1
            self.pending = {}
        t0 = time.monotonic()
        while True:
            self.publish()
            with self.cond:
                self.cond.wait_for(lambda: len(self.pending) >= self.workers, self.republish_s)
                if len(self.pending) >= self.workers:
                    tds = [self.pending[w] for w in sorted(self.pending)]
                    self.pending = {}
                    break
                have = sorted(self.pending)
            if time.monotonic() - t0 > self.round_timeout:
                raise RoundTimeout(f"round {self.round}: segments from {have} only, {self.workers} "
                                   f"workers expected after {self.round_timeout:.0f} s")
        return torch.cat(tds, dim=0)

    def step(self, train_actor: bool = True) -> dict:
        ro = self.gather()
        self.tr.steps += ro.numel()
        out = self.tr.a2c_update(ro, train_actor)
        out["workers"] = self.workers
        with self.cond:
            self.round += 1
        return out

    def run(self, total_steps: int | None = None, time_budget_s: float | None = None,
            callback=None) -> list[dict]:
        """As :meth:`Trainer.run`: imitation warm start in-process, critic warm-up and A2C rounds
        over the bus, until ``total_steps`` env steps or the time budget."""
        tr = self.tr
        total = int(total_steps or tr.pre.total_steps)
        t0 = tr.start_run(total, f"seed {tr.seed} (zenoh)")
        bar = tr._bar
        first = tr.iters == 0
        if tr.fresh:
            tr.imitate()
        warm = tr.pre.critic_warmup_iters if first else 0
        rounds = 0
        while tr.steps < total:
            if time_budget_s is not None and time.perf_counter() - t0 > time_budget_s:
                break
            tr._log(self.step(train_actor=rounds >= warm))
            rounds += 1
            if rounds % max(1, tr.log_every * 10) == 0:
                log.info("round %d: %d env steps, %.0f steps/s", self.round, tr.steps,
                         tr.steps / max(1e-9, time.perf_counter() - t0))
            if callback is not None:
                callback(tr)
        if bar is not None:
            bar.close()
        return tr.history

    def summary(self) -> str:
        with self.cond:
            dropped = dict(self.dropped)
            per_worker = dict(self.segments)
        kinds = ("stale", "malformed", "nonfinite", "unexpected", "duplicate", "surplus")
        parts = [f"{k}={dropped.get(k, 0)}" for k in kinds]
        parts.append(f"codec_rejected={self.codec_rejected()}")
        workers = ",".join(f"{w}:{n}" for w, n in sorted(per_worker.items()))
        return (f"distributed: rounds={self.round} version={self.version} steps={self.tr.steps} "
                f"workers={self.workers} segments={workers} dropped " + " ".join(parts))
