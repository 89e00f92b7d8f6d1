"""The whole stack on an FR3 served by franka-sim, the communication constraints enforced.

Processes: a Zenoh router, ``a3cqp franka-sim`` (the FCI server, MuJoCo at 1 kHz, port 1337),
``a3cqp controller --robot franka`` (libfranka's 1 kHz loop in that process), the six agents, the
peg-in-hole job (its free-motion targets: franka-sim has no hole) and, with ``--dashboard``, the
dashboard. For ``--seconds`` (default 60) after the first cycle, this process reads
``robot/status`` (10 Hz) and ``controller/status`` (100 Hz) off the bus:

- ``cycles``: control cycles in the window; ``violations``: faults of the loop in it (a
  communication-constraints violation, a reflex, a contract stop: all end the motion);
- ``success_rate_median`` / ``success_rate_min``: libfranka's ``control_command_success_rate``
  (the share of the last cycles whose command reached the arm in time), the median of the 10 Hz
  samples and the minimum of the per-status minima (each after the warm-up);
- ``compute_p50_us`` / ``compute_p99_us``: the controller's own work per cycle (readOnce's return
  to writeOnce's call), medians over the 10 Hz status of the loop's 10 s window;
- ``tracking_error_p50_mm`` / ``_p99_mm``: |x_d - x| of the tool tip at 100 Hz.

    .venv/bin/python benchmarks/fr3_loop.py [--seconds 60] [--dashboard]
Target: 0 violations and success_rate_median >= 0.95 over >= 60 s on this machine's 2 cores.
franka-sim listens on the fixed port 1337: run one at a time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time

import numpy as np
from _common import REPO, report, router_process

sys.path.insert(0, str(REPO / "tests"))
from stack_helpers import ServiceProcess  # noqa: E402

from a3cqp.v1 import control_pb2, robot_pb2  # noqa: E402
from services.common.bus import Bus  # noqa: E402
from services.common.config import load_config  # noqa: E402
from services.common.keys import AXES  # noqa: E402


def start_fr3_stack(endpoint: str, job: str | None = "peg-in-hole", dashboard: bool = False,
                    server_priority: int | None = None) -> list:
    """franka-sim, the controller on it, the agents, the job (and the dashboard), each ready."""
    env = {}
    server = ["franka-sim"] + ([] if server_priority is None else ["--priority", str(server_priority)])
    procs = [ServiceProcess(server, endpoint, env)]
    procs[0].wait_for_line("listening on port 1337", timeout=120)
    controller = ["controller", "--robot", "franka", "--robot-ip", "127.0.0.1"]
    procs.append(ServiceProcess(controller, endpoint, env))
    procs[-1].wait_for_line("connected to 127.0.0.1", timeout=120)
    agents = [ServiceProcess(["agent", "--axis", axis], endpoint, env) for axis in AXES]
    for agent in agents:
        agent.wait_for_line("policy", timeout=120)
    procs += agents
    if job:
        procs.append(ServiceProcess(["job", job], endpoint, env))
        procs[-1].wait_for_line("waiting for", timeout=120)
    if dashboard:
        procs.append(ServiceProcess(["dashboard", "--port", "0"], endpoint, env))
    return procs


class Watch:
    """robot/status and controller/status as they come."""

    def __init__(self, bus: Bus):
        self.robot: list = []
        self.errors: list[float] = []
        self.safe: list[bool] = []
        self.faults: list = []
        self.first = threading.Event()
        bus.subscribe(bus.keys.robot_status, robot_pb2.RobotStatus, self._on_robot)
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, self._on_status)
        bus.subscribe(bus.keys.robot_fault, robot_pb2.RobotFault, lambda m, _k: self.faults.append(m))

    def _on_robot(self, msg, _key) -> None:
        self.robot.append(msg)
        if msg.cycles > 0:
            self.first.set()

    def _on_status(self, msg, _key) -> None:
        self.safe.append(msg.safe_weights)
        if len(msg.target.position) == 3:
            self.errors.append(float(np.linalg.norm(np.subtract(msg.target.position, msg.pose.position))))


def measure(seconds: float, dashboard: bool, server_priority: int | None) -> dict:
    cfg = load_config()
    with router_process() as endpoint:
        procs = start_fr3_stack(endpoint, dashboard=dashboard, server_priority=server_priority)
        try:
            with Bus("fr3-bench", cfg, health=False, connect=[endpoint]) as bus:
                watch = Watch(bus)
                if not watch.first.wait(60):
                    raise RuntimeError("the controller ran no cycle:\n" + procs[1].output)
                start = len(watch.robot)
                faults0 = len(watch.faults)
                errors0, safe0 = len(watch.errors), len(watch.safe)
                time.sleep(seconds)  # the measurement window itself
                window = watch.robot[start:]
                errors = np.array(watch.errors[errors0:]) * 1e3
                safe = watch.safe[safe0:]
                faults = [f for f in watch.faults[faults0:] if not f.cleared]
        finally:
            for proc in reversed(procs):
                proc.stop()
    running = [s for s in window if s.state == "running"]
    return {
        "seconds": seconds,
        "cycles": int(window[-1].cycles - window[0].cycles),
        "violations": len(faults),
        "fault_kinds": sorted({f.kind for f in faults}),
        "success_rate_median": round(statistics.median(s.success_rate for s in running), 4),
        "success_rate_min": round(min(s.success_rate_min for s in running), 4),
        "compute_p50_us": round(statistics.median(s.compute_p50_us for s in running), 1),
        "compute_p99_us": round(statistics.median(s.compute_p99_us for s in running), 1),
        "contract_limited": int(window[-1].contract_limited),
        "agents_fresh_share": round(1.0 - float(np.mean(safe)), 3) if safe else 0.0,
        "targets_share": round(len(errors) / max(len(safe), 1), 3),
        "tracking_error_p50_mm": round(float(np.percentile(errors, 50)), 2) if len(errors) else None,
        "tracking_error_p99_mm": round(float(np.percentile(errors, 99)), 2) if len(errors) else None,
        "cpus": os.cpu_count(),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--dashboard", action="store_true", help="also run the dashboard")
    parser.add_argument("--server-priority", type=int, help="franka-sim's SCHED_FIFO priority "
                                                             "(default: a3cqp franka-sim's)")
    args = parser.parse_args()
    report(measure(args.seconds, args.dashboard, args.server_priority))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
