"""``a3cqp rollout-worker``: batched point-mass environments acting with the trainer's policy.

Synchronous A2C (the paper's [22]): the worker waits for a policy version newer than the one it
last used on ``train/policy`` (validated by :func:`services.agents.policy_bus.from_message`: hash,
law parameters, names, shapes, finite values; a refused one is counted and logged), runs
``n_steps`` agent steps of its ``--envs`` environments with it (Gaussian exploration) and publishes
the segment (policy version, round = the policy's ``stamp.step``) on ``train/rollouts/<worker>``
(format: :mod:`training.distributed`).  Then it waits for the next version.  The environments
carry on across rounds, as in the in-process trainer.  Scenario seeds are disjoint per ``--index``.

    a3cqp rollout-worker --worker w0 --index 0 --preset default
"""

from __future__ import annotations

import argparse
import logging
import re
import threading

import torch

from a3cqp.v1 import train_pb2
from services.agents import law
from services.agents.policy import PolicyError, build
from services.agents.policy_bus import from_message
from services.common.bus import Bus
from services.common.config import load_config
from services.common.lifecycle import stop_on_signals
from training.distributed import encode_segment
from training.env import PointMassEnv
from training.rollout_loop import collect, explore
from training.trainer import PRESETS

log = logging.getLogger("a3cqp.rollout")
INDEX_STRIDE = 64          # at most this many workers get disjoint scenario seeds


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--worker", default=None, help="worker name, one key chunk (default w<index>)")
    parser.add_argument("--index", type=int, default=0, help="worker index: disjoint scenario seeds")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default",
                        help="must match the trainer's (observation, network, n_steps)")
    parser.add_argument("--envs", type=int, default=0, help="environments (default: the preset's)")
    parser.add_argument("--seed", type=int, default=0, help="exploration and scenario seed")
    parser.add_argument("--rounds", type=int, default=0, help="exit after N rounds (0: run until stopped)")
    parser.add_argument("--idle-exit", type=float, default=0.0,
                        help="exit when no new policy came for this many seconds (0: never)")


class RolloutWorker:
    """One worker's environments and policy; :meth:`serve` runs rounds until ``stop``."""

    def __init__(self, cfg, bus: Bus, name: str, index: int, preset, envs: int, seed: int):
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
            raise ValueError(f"worker name {name!r} must be one key chunk ([A-Za-z0-9_.-])")
        if not 0 <= index < INDEX_STRIDE:
            raise ValueError(f"--index must be in [0, {INDEX_STRIDE})")
        self.bus, self.name, self.pre = bus, name, preset
        self.law = law.law_params(cfg, "x")
        torch.manual_seed(seed * 7919 + index + 1)
        n = envs or preset.num_envs
        base = (seed + 1) * 10_000_019 + 5_000_000

        def seeds(episode: int) -> list[int]:
            start = base + (episode * INDEX_STRIDE + index) * n
            return list(range(start, start + n))

        self.env = PointMassEnv(cfg, n, preset.obs_mode, seeds_fn=seeds)
        self.td = self.env.reset()
        self.actor, _ = build(preset.obs_mode, preset.hidden, None, False)
        self.actor.version = 0
        self.cond = threading.Condition()
        self.next: tuple | None = None           # (actor, round) waiting to be used
        self.rounds = 0
        self.pub = bus.publisher(bus.keys.rollouts(name))
        bus.subscribe(bus.keys.policy, train_pb2.PolicyParameters, self._on_policy)

    def _on_policy(self, msg, key: str) -> None:
        with self.cond:
            newest = self.next[0].version if self.next else self.actor.version
            current = self.actor
        if msg.version <= newest:
            self.bus.counters.add("policy_repeats")   # the trainer re-publishes while it waits
            return
        try:
            actor = from_message(msg, current, self.law)
        except PolicyError as exc:
            self.bus.reject(key, f"policy refused: {exc}")
            return
        with self.cond:
            if self.next is None or actor.version > self.next[0].version:
                self.next = (actor, int(msg.stamp.step))
                self.cond.notify_all()

    def rollout(self):
        ro, last = collect(self.env, explore(self.actor), self.pre.n_steps, self.td)
        self.td = self.env.reset() if bool(last["done"].any()) else last
        return ro

    def serve(self, stop: threading.Event, max_rounds: int = 0, idle_exit: float = 0.0) -> int:
        idle = 0.0
        while not stop.is_set() and (max_rounds <= 0 or self.rounds < max_rounds):
            with self.cond:
                got = self.cond.wait_for(lambda: self.next is not None or stop.is_set(), 0.5)
                item, self.next = (self.next, None) if got and self.next is not None else (None, None)
            if item is None:
                idle += 0.5
                if idle_exit and idle >= idle_exit:
                    log.info("rollout-worker %s: no new policy for %.0f s, exiting", self.name, idle)
                    break
                continue
            idle = 0.0
            self.actor, round_ = item
            ro = self.rollout()
            self.pub.put(encode_segment(ro, self.name, self.actor.version, round_))
            self.rounds += 1
            if self.rounds == 1 or self.rounds % 100 == 0:
                print(f"rollout-worker {self.name}: round {round_} published "
                      f"(policy {self.actor.version}, {ro.numel()} steps)", flush=True)
        return self.rounds


def main(args) -> int:
    torch.set_num_threads(1)
    cfg = load_config(args.config)
    name = args.worker or f"w{args.index}"
    stop = stop_on_signals()
    bus = Bus(f"rollout-{name}", cfg, announce=False)
    try:
        try:
            worker = RolloutWorker(cfg, bus, name, args.index, PRESETS[args.preset], args.envs, args.seed)
        except ValueError as exc:
            print(f"a3cqp rollout-worker: {exc}", flush=True)
            return 2
        bus.announce()
        print(f"rollout-worker {name}: ready ({worker.env.num_envs} envs, preset {args.preset}, "
              f"publishing on {bus.keys.rollouts(name)})", flush=True)
        rounds = worker.serve(stop, args.rounds, args.idle_exit)
        print(f"rollout-worker {name}: {rounds} rounds, counters {bus.counters.snapshot()}", flush=True)
    finally:
        bus.close()  # bounded: a hanging Zenoh close never keeps the worker from exiting
    return 0
