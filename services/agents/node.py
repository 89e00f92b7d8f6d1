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
import threading
import time
from pathlib import Path

from a3cqp.v1 import agent_pb2, train_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES
from services.common.lifecycle import stop_on_signals

log = logging.getLogger("a3cqp.agent")
REPO = Path(__file__).resolve().parents[2]
TRANSLATIONAL = AXES[:3]
MODES = ("learned", "ik", "blend", "rule")


class FixedBlend:
    """The fixed-weights baseline: the same outputs whatever the observation."""

    def __init__(self, cfg, axis: str):
        from services.agents.law import AdapterOutput

        i = AXES.index(axis)
        w = cfg.agents.blend_weights[3 * i: 3 * i + 3]
        total = sum(w) or 1.0
        self.out = AdapterOutput(w[0] / total, w[1] / total, w[2] / total, cfg.agents.blend_fd[i],
                                 (0.0, 0.0, 0.0, 0.0))
        self.w_breve, self.fd = None, None

    def reset(self) -> None:
        pass

    def tick(self, _obs):
        return self.out


def baseline_policy(mode: str):
    """The action function of a rule-based baseline, on the law's features."""
    import torch

    from services.agents.law import fig5_rule

    if mode == "ik":
        action = torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=torch.float64)
        return lambda _features: action
    return lambda features: fig5_rule(features[..., :3])


def make_adapter(cfg, axis: str, mode: str, actor):
    from services.agents.law import AxisAdapter

    if mode == "blend":
        return FixedBlend(cfg, axis)
    if mode in ("ik", "rule"):
        return AxisAdapter(cfg, axis, baseline_policy(mode), obs_mode="law")
    return AxisAdapter(cfg, axis, actor)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--axis", required=True, choices=AXES, help="the local axis this agent adapts")
    parser.add_argument("--policy", type=Path, help="checkpoint (default: agents.policy)")
    parser.add_argument("--mode", choices=MODES, default="learned",
                        help="learned: the policy; baselines: ik (IK only), blend (fixed hand-tuned "
                             "weights), rule (the Fig. 5 rule through the same law)")


def policy_path(cfg, override: Path | None) -> Path:
    path = Path(override or cfg.agents.policy)
    return path if path.is_absolute() else REPO / path


class AgentNode:
    def __init__(self, cfg, bus: Bus, axis: str, actor, law, mode: str = "learned"):
        self.cfg, self.bus, self.axis, self.mode = cfg, bus, axis, mode
        self.index = AXES.index(axis)
        self.law = law
        self.actor = actor
        self.adapter = make_adapter(cfg, axis, mode, actor)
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

        if self.mode != "learned":
            self.bus.reject(key, f"policy ignored: this agent runs the {self.mode!r} baseline")
            return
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
    stop = stop_on_signals()
    with Bus(f"agent-{args.axis}", cfg, announce=False) as bus:
        AgentNode(cfg, bus, args.axis, actor, law, args.mode)
        bus.announce()
        log.info("agent %s: %s policy %s (version %d)", args.axis, args.mode, path.name,
                 getattr(actor, "version", 0))
        stop.wait()
    return 0
