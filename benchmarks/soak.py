"""Soak: the full stack in realtime for ``--minutes`` (default 10), recorder included.

Reports the simulator's late-step fraction, every service's rejected samples, the resident memory
of each process at the start (after a warm-up) and at the end, and the recorder's drops.  Each
process runs at the priority ``a3cqp up`` gives it (``cpu_shares`` of ``deploy/compose.yaml`` as a
nice value; ``--no-priorities``: all at nice 0).

    .venv/bin/python benchmarks/soak.py [--minutes 10] [--warmup 20] [--no-priorities]
Targets: late_fraction < 0.001, rss_growth < 0.05 (the largest relative growth of any process),
dropped == 0.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

from _common import report, router_process, start_service, stop_services

from a3cqp.v1 import health_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES
from services.launcher.compose import load_compose


def rss_bytes(pid: int) -> int:
    """Resident set size of a process from /proc (Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--warmup", type=float, default=20.0, help="seconds before the first sample")
    parser.add_argument("--no-priorities", action="store_true",
                        help="start every process at nice 0 instead of deploy/compose.yaml's cpu_shares")
    args = parser.parse_args()
    priorities = {spec.group: spec.nice for spec in load_compose(profiles=("record",))}
    recording = Path(tempfile.mkdtemp()) / "soak.mcap"
    with router_process() as endpoint:
        cfg = load_config(overrides={"bus": {"router_endpoint": endpoint}})
        health: dict[str, health_pb2.Health] = {}
        lock = threading.Lock()
        with Bus("bench-soak", cfg, health=False) as bus:
            def on_health(msg, _key):
                with lock:
                    health[msg.service] = msg

            bus.subscribe(bus.keys.health("*"), health_pb2.Health, on_health)
            def start(group: str, service_args: list[str]):
                nice = priorities.get(group, 0) if not args.no_priorities else 0
                return start_service(service_args, endpoint, wrap=["nice", "-n", str(nice)] if nice else None)

            procs = {"recorder": start("recorder", ["record", str(recording)]),
                     "controller": start("controller", ["controller", "--clock", "realtime"])}
            procs.update({f"agent-{a}": start("agents", ["agent", "--axis", a]) for a in AXES})
            procs["job"] = start("job", ["job", "peg-in-hole", "--cycles", "0"])
            procs["sim"] = start("sim", ["sim", "--scene", "peg_in_hole", "--clock", "realtime"])
            try:
                time.sleep(args.warmup)  # a benchmark's warm-up, not a test waiting for an event
                with lock:
                    start = {name: msg for name, msg in health.items()}
                rss0 = {name: rss_bytes(p.pid) for name, p in procs.items()}
                time.sleep(args.minutes * 60)
                with lock:
                    end = {name: msg for name, msg in health.items()}
                rss1 = {name: rss_bytes(p.pid) for name, p in procs.items()}
            finally:
                stop_services(list(procs.values()))
    steps = end["sim"].stamp.step - start["sim"].stamp.step
    late = end["sim"].late - start["sim"].late
    growth = {name: (rss1[name] - rss0[name]) / rss0[name] for name in rss0 if rss0[name]}
    rejected = {name: end[name].rejected - start.get(name, end[name]).rejected for name in end}
    recorder = end.get("recorder")
    dropped = sum(v for k, v in recorder.counters.items() if k.startswith("dropped/")) if recorder else None
    figures = {
        "minutes": args.minutes, "sim_steps": steps, "priorities": not args.no_priorities,
        "late_fraction": round(late / max(steps, 1), 5),
        "rejected": sum(rejected.values()),
        "rss_growth": round(max(growth.values()), 4),
        "rss_growth_by_process": {k: round(v, 4) for k, v in growth.items()},
        "rss_mb_end": {k: round(v / 2**20, 1) for k, v in rss1.items()},
        "dropped": dropped,
        "targets": {"late_fraction": 0.001, "rss_growth": 0.05, "dropped": 0},
    }
    report(figures)


if __name__ == "__main__":
    main()
