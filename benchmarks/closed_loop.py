"""The closed loop as separate processes over Zenoh: sim + controller + six agents + job.

Lockstep: ``--sim-seconds`` of simulated time (default 10) as fast as the machine allows; the
real-time factor is simulated seconds per wall second, read from the simulator's health (no probe
on the 1 kHz keys).  Realtime: ``--realtime-seconds`` (default 60) paced at 1 kHz; the late-step
fraction is the simulator's ``late`` counter over its steps.

    .venv/bin/python benchmarks/closed_loop.py [--sim-seconds 10] [--realtime-seconds 60]
Targets: realtime_factor >= 3 (lockstep), late_fraction < 0.001 (realtime).
"""

from __future__ import annotations

import argparse
import threading
import time

from _common import report, router_process, start_service, stop_services

from a3cqp.v1 import health_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES


def run(endpoint: str, clock: str, seconds: float, wall_limit: float) -> dict:
    cfg = load_config(overrides={"bus": {"router_endpoint": endpoint}})
    bus = Bus("bench-closed-loop", cfg, health=False)
    alive, healths = set(), []
    ready = threading.Event()
    cond = threading.Condition()
    names = {"controller", "job", "sim"} | {f"agent-{a}" for a in AXES}

    def on_alive(name, up):
        (alive.add if up else alive.discard)(name)
        if names - {"sim"} <= alive:
            ready.set()

    def on_health(msg, _key):
        with cond:
            healths.append((time.perf_counter(), msg))
            cond.notify_all()

    bus.watch_alive(on_alive)
    bus.subscribe(bus.keys.health("sim"), health_pb2.Health, on_health)
    procs = [start_service(["controller", "--clock", clock], endpoint)]
    procs += [start_service(["agent", "--axis", a], endpoint) for a in AXES]
    procs.append(start_service(["job", "peg-in-hole", "--cycles", "0"], endpoint))
    try:
        if not ready.wait(180):
            raise RuntimeError(f"services did not come up: {sorted(names - alive)}")
        procs.append(start_service(["sim", "--scene", "peg_in_hole", "--clock", clock], endpoint))
        target = int(seconds / cfg.clock.dt)
        with cond:
            # From the first health with the loop running to the one past the target step.
            cond.wait_for(lambda: any(m.stamp.step > 0 for _, m in healths), 120)
            start_t, first = next((t, m) for t, m in healths if m.stamp.step > 0)
            ok = cond.wait_for(lambda: healths[-1][1].stamp.step >= first.stamp.step + target, wall_limit)
            end_t, last = healths[-1]
        steps = last.stamp.step - first.stamp.step
        return {"steps": steps, "wall_s": end_t - start_t, "sim_s": steps * cfg.clock.dt,
                "late": last.late - first.late, "complete": bool(ok),
                "sim_loop_p50_us": last.loop_p50_us, "sim_loop_p99_us": last.loop_p99_us}
    finally:
        stop_services(procs)
        bus.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=10.0)
    parser.add_argument("--realtime-seconds", type=float, default=60.0)
    parser.add_argument("--skip-realtime", action="store_true")
    args = parser.parse_args()
    figures = {}
    with router_process() as endpoint:
        lock = run(endpoint, "lockstep", args.sim_seconds, wall_limit=600)
        figures.update({"realtime_factor": round(lock["sim_s"] / lock["wall_s"], 3),
                        "lockstep_steps_per_s": round(lock["steps"] / lock["wall_s"], 1),
                        "lockstep_sim_s": round(lock["sim_s"], 2), "lockstep_complete": lock["complete"]})
    if not args.skip_realtime:
        with router_process() as endpoint:
            rt = run(endpoint, "realtime", args.realtime_seconds, wall_limit=args.realtime_seconds * 3)
            figures.update({"late_fraction": round(rt["late"] / max(rt["steps"], 1), 5),
                            "realtime_steps": rt["steps"],
                            "realtime_rate_hz": round(rt["steps"] / rt["wall_s"], 1)})
    figures.update({"target_realtime_factor": 3.0, "target_late_fraction": 0.001})
    report(figures)


if __name__ == "__main__":
    main()
