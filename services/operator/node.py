"""``a3cqp operator SCENARIO``: scripted operator forces on ``operator/wrench`` (link 7).

The scenario's clock starts at the first ``controller/status`` seen; the wrench is republished
every ``--period`` steps and lasts four periods in the simulator (a late update does not leave a
gap; the push stops by itself when this process stops).  A new sim episode restarts the scenario.
The simulator applies a wrench when it arrives, so in lockstep an operator run is repeatable only
to within a few steps.
"""

from __future__ import annotations

import argparse
import logging
import sys

from a3cqp.v1 import control_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.lifecycle import stop_on_signals

log = logging.getLogger("a3cqp.operator")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="a shipped scenario (relocate, disengage, perturb) or a YAML file")
    parser.add_argument("--period", type=int, default=10, help="steps between wrench updates (10: 100 Hz)")
    parser.add_argument("--loop", action="store_true", help="start the scenario again when it ends")


class OperatorNode:
    def __init__(self, bus: Bus, operator, period: int, dt: float, loop: bool):
        self.bus, self.operator, self.period, self.dt, self.loop = bus, operator, period, dt, loop
        self.t0 = None
        self.episode = None
        self.pub = bus.publisher(bus.keys.operator_wrench)
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, self._on_status)

    def _on_status(self, msg, _key) -> None:
        if msg.stamp.step % self.period or len(msg.pose.position) != 3:
            return
        if msg.episode != self.episode or self.t0 is None:
            self.episode, self.t0 = msg.episode, msg.stamp.sim_time
            self.operator.reset()
        t = msg.stamp.sim_time - self.t0
        # (a scenario of phase-waiting segments only has end_s 0: it re-arms on each phase entry)
        if self.loop and self.operator.end_s > 0 and t >= self.operator.end_s:
            self.t0, t = msg.stamp.sim_time, 0.0
        quat = list(msg.pose.quaternion) if len(msg.pose.quaternion) == 4 else None
        wrench = self.operator.wrench(t, list(msg.pose.position), msg.phase, quat)
        out = control_pb2.OperatorWrench(wrench=wrench.tolist(), source="operator",
                                         duration_s=4 * self.period * self.dt)
        out.stamp.step, out.stamp.sim_time = msg.stamp.step, msg.stamp.sim_time
        self.pub.put(out)
        self.bus.set_step(msg.stamp.step, msg.stamp.sim_time)


def prepare(args) -> None:
    """A standby's head start: the scenario's module."""
    import services.operator.scenario  # noqa: F401


def main(args) -> int:
    from services.operator.scenario import Operator, ScenarioError, load

    try:
        name, segments = load(args.scenario)
    except ScenarioError as exc:
        print(f"a3cqp operator: {exc}", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    stop = stop_on_signals()
    with Bus("operator", cfg, announce=False) as bus:
        OperatorNode(bus, Operator(segments), args.period, cfg.clock.dt, args.loop)
        bus.announce()
        log.info("operator: scenario %s (%d segments, %.1f s)", name, len(segments),
                 Operator(segments).end_s)
        stop.wait()
    return 0
