"""``a3cqp agent --axis AXIS``: one per-axis adaptation agent (paper section IV) on the bus.

Each ``agent/obs`` (100 Hz) is answered on ``agent/<axis>/out`` with the observation's step, the
weights, ``f_d``, the raw action and the policy version.  An observation older than the last one
answered, or more than ``agents.stale_after_ticks`` ticks behind the newest seen, is not acted on:
the last output is held, counted and published with ``held``; ``clock.STALE_RESYNC`` older ones
in a row (a restarted simulator, a bogus future step before) restart it afresh, as a new episode
does: it resets the integrators.
A policy on ``train/policy`` is validated and swapped in between two ticks; a bad one is refused,
counted and logged.

``--mode train`` (fine-tuning on the full system; default of ``--mode``: ``$A3CQP_AGENT_MODE``, so that
``a3cqp up --set A3CQP_AGENT_MODE=train`` starts all six so): the learned policy, *sampled*, and the
transitions published as segments of the ``--preset``'s ``n_steps`` on
``train/rollouts/agent-<axis>`` for ``a3cqp train --rollouts zenoh``. That mode is the trainer's: the
command line starts it from :mod:`training.agent_worker`, which hands this node its run
(:class:`training.agent_worker.TrainingMode`, in place of :class:`Acting`; torch and the trainer are
never imported here).
The first ``train/policy`` is taken whatever its version (the trainer numbers its own), later ones
must be newer; a re-published version is counted as ``policy_repeats``.  The answer is published
before a finished segment is encoded and published.
"""

from __future__ import annotations

import argparse
import logging
import os
import threading
import time
from pathlib import Path

import numpy as np

from a3cqp.v1 import agent_pb2, train_pb2
from services.common.bus import Bus
from services.common.clock import STALE_RESYNC
from services.common.config import load_config
from services.common.keys import AXES
from services.common.lifecycle import stop_on_signals

log = logging.getLogger("a3cqp.agent")
REPO = Path(__file__).resolve().parents[2]
TRANSLATIONAL = AXES[:3]
MODES = ("learned", "ik", "blend", "rule", "train")
MODE_ENV = "A3CQP_AGENT_MODE"
LEARNED = ("learned", "train")          # the modes that run (and hot-swap) the learned policy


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
    from services.agents.law import fig5_rule

    if mode == "ik":
        action = np.array([1.0, -1.0, -1.0, -1.0])
        return lambda _features: action
    return lambda features: fig5_rule(features[..., :3])


def make_adapter(cfg, axis: str, mode: str, actor):
    from services.agents.law import AxisAdapter

    if mode == "blend":
        return FixedBlend(cfg, axis)
    if mode in ("ik", "rule"):
        return AxisAdapter(cfg, axis, baseline_policy(mode), obs_mode="law")
    return AxisAdapter(cfg, axis, actor)


def default_mode() -> str:
    """``$A3CQP_AGENT_MODE`` or "learned" (checked in :func:`main`: argparse leaves defaults be)."""
    return os.environ.get(MODE_ENV, "") or "learned"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--axis", required=True, choices=AXES, help="the local axis this agent adapts")
    parser.add_argument("--policy", type=Path,
                        help="checkpoint (default: agents.policy; --mode train: agents.train_policy)")
    parser.add_argument("--mode", choices=MODES, default=default_mode(),
                        help="learned: the policy; baselines: ik (IK only), blend (fixed hand-tuned "
                             "weights), rule (the Fig. 5 rule through the same law); train: the policy "
                             "sampled, transitions published for `a3cqp train --rollouts zenoh` "
                             f"(default: ${MODE_ENV} or learned)")
    parser.add_argument("--preset", default="default",
                        help="train: the trainer's preset (its n_steps, observation and network)")
    parser.add_argument("--seed", type=int, default=0, help="train: seed of the exploration noise")


class Acting:
    """How the node answers an observation outside training: its adapter's tick (the policy's mean,
    or a baseline), no segments. The training run (:class:`training.agent_worker.TrainingMode`) has
    the same methods and samples, records and publishes segments."""

    publishes_segments = False

    def __init__(self, cfg, axis: str, mode: str, actor):
        self.adapter = make_adapter(cfg, axis, mode, actor)

    def reset(self, _why: str, _counters) -> None:
        """A new episode, or the steps went back: the law's initial state."""
        self.adapter.reset()

    def gap(self, _counters) -> None:
        """Observations were missed (nothing recorded to drop)."""

    def tick(self, e_x: float, f_env: float, f_ope: float, _xdot: float):
        """The output for this axis's signed observation, and no segment."""
        return self.adapter.tick((e_x, f_env, f_ope)), None

    def policy_floor(self) -> int | None:
        """The version a new policy must exceed beyond the checkpoint's rule (None: that rule alone)."""
        return None

    def swap(self, actor, _step: int, _counters) -> bool:
        """Hot-swap to ``actor`` between two ticks: the integrators carry on."""
        self.adapter = self.adapter.with_policy(actor)
        return True


def policy_path(cfg, override: Path | None, key: str = "policy") -> Path:
    """``override``, or the configuration's ``agents.<key>``, relative to the repository root."""
    path = Path(override or getattr(cfg.agents, key))
    return path if path.is_absolute() else REPO / path


class AgentNode:
    def __init__(self, cfg, bus: Bus, axis: str, actor, law, mode: str = "learned", run=None):
        """``run``: how an observation is answered, :class:`Acting` (the default) or, in ``train``
        mode, the trainer's (:class:`training.agent_worker.TrainingMode`)."""
        if (mode == "train") != (run is not None):
            raise ValueError("the train mode takes the trainer's run, and only it")
        self.cfg, self.bus, self.axis, self.mode = cfg, bus, axis, mode
        self.index = AXES.index(axis)
        self.law = law
        self.actor = actor
        self.run = run if run is not None else Acting(cfg, axis, mode, actor)
        self.worker = f"agent-{axis}"
        if self.run.publishes_segments:
            self.rollout_pub = bus.publisher(bus.keys.rollouts(self.worker))
        self.lock = threading.Lock()
        self.last_step = -1
        self.stale_obs = 0
        self.episode = None
        self.last = None
        self.decimation = cfg.clock.agent_decimation
        self.pub = bus.publisher(bus.keys.agent_out(axis))
        bus.subscribe(bus.keys.agent_obs, agent_pb2.AgentObservation, self._on_obs)
        bus.subscribe(bus.keys.policy, train_pb2.PolicyParameters, self._on_policy)

    def _on_obs(self, msg, _key) -> None:
        t0 = time.perf_counter()
        segment = None
        with self.lock:
            step = msg.stamp.step
            if msg.episode != self.episode:
                self.run.reset("episode", self.bus.counters)
                self.episode = msg.episode
                self.last_step = -1
            stale = step <= self.last_step
            self.stale_obs = self.stale_obs + 1 if stale else 0
            if self.stale_obs >= STALE_RESYNC:  # the steps went back for good: start afresh
                self.bus.counters.add("resyncs")
                self.run.reset("resync", self.bus.counters)
                self.stale_obs, self.last_step, stale = 0, -1, False
            if stale:
                self.bus.counters.add("held")
                self.bus.reject(self.bus.keys.agent_obs, f"observation {step} is not newer than "
                                f"{self.last_step}: output held")
                out, held = self.last, True
            else:
                lag = (step - self.last_step) // self.decimation if self.last_step >= 0 else 1
                if lag > self.cfg.agents.stale_after_ticks:
                    self.bus.counters.add("gaps")
                    self.run.gap(self.bus.counters)
                i = self.index
                out, segment = self.run.tick(msg.e_x[i], msg.f_env[i], msg.f_ope[i], msg.xdot[i])
                self.last, self.last_step, held = out, step, False
            if out is None:
                return
            reply = agent_pb2.AgentOutput(axis=self.axis, w1=out.w1, w2=out.w2, w3=out.w3, f_d=out.fd,
                                          action=list(out.action), held=held,
                                          policy_version=getattr(self.actor, "version", 0))
            reply.stamp.step, reply.stamp.sim_time = step, msg.stamp.sim_time
            self.pub.put(reply)
        if segment is not None:     # after the answer: the lockstep path does not wait for it
            self.rollout_pub.put(segment.encode(self.worker))
            self.bus.counters.add("segments")
        self.bus.set_step(step, msg.stamp.sim_time)
        self.bus.loop.record(time.perf_counter() - t0)

    def _on_policy(self, msg, key) -> None:
        from services.agents.policy_format import PolicyError

        if self.mode not in LEARNED:
            self.bus.reject(key, f"policy ignored: this agent runs the {self.mode!r} baseline")
            return
        from services.agents.policy_bus import from_message

        with self.lock:
            floor = self.run.policy_floor()
        if floor is not None and msg.version == floor:
            self.bus.counters.add("policy_repeats")  # re-published while the trainer waits
            return
        try:
            actor = from_message(msg, self.actor, self.law, strict=self.axis in TRANSLATIONAL, floor=floor)
        except PolicyError as exc:
            self.bus.reject(key, f"policy refused: {exc}")
            return
        with self.lock:  # between two ticks: the integrators carry on with the new policy
            if not self.run.swap(actor, msg.stamp.step, self.bus.counters):
                return                          # a newer one came in meanwhile
            self.actor = actor
        self.bus.counters.add("policy_swaps")
        log.info("agent %s: policy version %d loaded from the bus", self.axis, actor.version)


def load_actor(path: Path, law, axis: str):
    """The policy the agent runs, on numpy (:mod:`services.agents.runtime_policy`: torch is never
    imported, so that a restarted agent rejoins fast).  Raises PolicyError / FileNotFoundError."""
    from services.agents.runtime_policy import load_runtime_policy

    return load_runtime_policy(path, law, axis in TRANSLATIONAL)[0]


def load_agent_policy(args, loader, key: str = "policy"):
    """What the command line's agent runs: (cfg, the law's parameters, the policy's path — ``--policy``
    or ``agents.<key>`` — and the actor that ``loader(path, law, axis)`` gives), or None, said why,
    when the policy cannot be used."""
    from services.agents.law import law_params
    from services.agents.policy_format import PolicyError

    cfg = load_config(args.config)
    law = law_params(cfg, args.axis)
    path = policy_path(cfg, args.policy, key)
    try:
        return cfg, law, path, loader(path, law, args.axis)
    except (PolicyError, FileNotFoundError) as exc:
        print(f"a3cqp agent: cannot use the policy {path}: {exc}", flush=True)
        return None


def prepare(args) -> None:
    """A standby's head start: the law and the policy's loaders."""
    import services.agents.law  # noqa: F401
    import services.agents.policy_bus  # noqa: F401
    import services.agents.policy_format  # noqa: F401
    import services.agents.runtime_policy  # noqa: F401


def main(args) -> int:
    if args.mode not in MODES:
        print(f"a3cqp agent: mode {args.mode!r} (${MODE_ENV}) is not one of {MODES}", flush=True)
        return 2
    if args.mode == "train":  # the command line runs training.agent_worker for it
        print("a3cqp agent: the train mode runs from training.agent_worker (a3cqp agent --mode train)",
              flush=True)
        return 2
    loaded = load_agent_policy(args, load_actor)
    if loaded is None:
        return 2
    cfg, law, path, actor = loaded
    stop = stop_on_signals()
    with Bus(f"agent-{args.axis}", cfg, announce=False) as bus:
        AgentNode(cfg, bus, args.axis, actor, law, args.mode)
        bus.announce()
        log.info("agent %s: %s policy %s (version %d)", args.axis, args.mode, path.name,
                 getattr(actor, "version", 0))
        stop.wait()
    return 0
