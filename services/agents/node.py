"""``a3cqp agent --axis AXIS``: one per-axis adaptation agent (paper section IV) on the bus.

Each ``agent/obs`` (100 Hz) is answered on ``agent/<axis>/out`` with the observation's step, the
weights, ``f_d``, the raw action and the policy version.  An observation older than the last one
answered, or more than ``agents.stale_after_ticks`` ticks behind the newest seen, is not acted on:
the last output is held, counted and published with ``held``.  A new episode resets the integrators.
A policy on ``train/policy`` is validated and swapped in between two ticks; a bad one is refused,
counted and logged.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
import time
from pathlib import Path

from a3cqp.v1 import agent_pb2, train_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES

log = logging.getLogger("a3cqp.agent")
REPO = Path(__file__).resolve().parents[2]
TRANSLATIONAL = AXES[:3]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--axis", required=True, choices=AXES, help="the local axis this agent adapts")
    parser.add_argument("--policy", type=Path, help="checkpoint (default: agents.policy)")


def policy_path(cfg, override: Path | None) -> Path:
    path = Path(override or cfg.agents.policy)
    return path if path.is_absolute() else REPO / path


class AgentNode:
    def __init__(self, cfg, bus: Bus, axis: str, actor, law):
        from services.agents.law import AxisAdapter

        self.cfg, self.bus, self.axis = cfg, bus, axis
        self.index = AXES.index(axis)
        self.law = law
        self.actor = actor
        self.adapter = AxisAdapter(cfg, axis, actor)
        self.lock = threading.Lock()
        self.last_step = -1
        self.episode = None
        self.last = None
        self.decimation = cfg.clock.agent_decimation
        self.pub = bus.publisher(bus.keys.agent_out(axis))
        bus.subscribe(bus.keys.agent_obs, agent_pb2.AgentObservation, self._on_obs)
        bus.subscribe(bus.keys.policy, train_pb2.PolicyParameters, self._on_policy)

    def _on_obs(self, msg, _key) -> None:
        t0 = time.perf_counter()
        with self.lock:
            step = msg.stamp.step
            if msg.episode != self.episode:
                self.adapter.reset()
                self.episode = msg.episode
                self.last_step = -1
            stale = step <= self.last_step
            if stale:
                self.bus.counters.add("held")
                self.bus.reject(self.bus.keys.agent_obs, f"observation {step} is not newer than "
                                f"{self.last_step}: output held")
                out, held = self.last, True
            else:
                lag = (step - self.last_step) // self.decimation if self.last_step >= 0 else 1
                if lag > self.cfg.agents.stale_after_ticks:
                    self.bus.counters.add("gaps")
                i = self.index
                out = self.adapter.tick((msg.e_x[i], msg.f_env[i], msg.f_ope[i]))
                self.last, self.last_step, held = out, step, False
            if out is None:
                return
            reply = agent_pb2.AgentOutput(axis=self.axis, w1=out.w1, w2=out.w2, w3=out.w3, f_d=out.fd,
                                          action=list(out.action), held=held,
                                          policy_version=getattr(self.actor, "version", 0))
            reply.stamp.step, reply.stamp.sim_time = step, msg.stamp.sim_time
            self.pub.put(reply)
        self.bus.set_step(step, msg.stamp.sim_time)
        self.bus.loop.record(time.perf_counter() - t0)

    def _on_policy(self, msg, key) -> None:
        from services.agents.law import AxisAdapter
        from services.agents.policy import PolicyError
        from services.agents.policy_bus import from_message

        try:
            actor = from_message(msg, self.actor, self.law, strict=self.axis in TRANSLATIONAL)
        except PolicyError as exc:
            self.bus.reject(key, f"policy refused: {exc}")
            return
        with self.lock:  # between two ticks: the integrators carry on with the new policy
            state = (self.adapter.w_breve, self.adapter.fd)
            self.actor = actor
            self.adapter = AxisAdapter(self.cfg, self.axis, actor)
            self.adapter.w_breve, self.adapter.fd = state
        self.bus.counters.add("policy_swaps")
        log.info("agent %s: policy version %d loaded from the bus", self.axis, actor.version)


def main(args) -> int:
    import torch

    from services.agents.law import law_params
    from services.agents.policy import PolicyError, load_checkpoint

    torch.set_num_threads(1)
    cfg = load_config(args.config)
    law = law_params(cfg, args.axis)
    path = policy_path(cfg, args.policy)
    try:
        actor, _critic, _law, _ckpt = load_checkpoint(path, law, strict=args.axis in TRANSLATIONAL)
    except (PolicyError, FileNotFoundError) as exc:
        print(f"a3cqp agent: cannot use the policy {path}: {exc}", flush=True)
        return 2
    actor.eval()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Bus(f"agent-{args.axis}", cfg, announce=False) as bus:
        AgentNode(cfg, bus, args.axis, actor, law)
        bus.announce()
        log.info("agent %s: policy %s (version %d)", args.axis, path.name, getattr(actor, "version", 0))
        stop.wait()
    return 0
