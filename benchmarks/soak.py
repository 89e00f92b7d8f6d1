"""Soak: the full stack in realtime for ``--minutes`` (default 10), recorder included.

Reports the simulator's late-step fraction, every service's rejected samples, the resident memory
of each process (sampled every 10 s after a warm-up; growth: the median of the last three samples
over that of the first three, since RSS churns by a few % between two readings) and the recorder's
drops.  Each
process runs at the priority ``a3cqp up`` gives it (``cpu_shares`` of ``deploy/compose.yaml`` as a
nice value; ``--no-priorities``: all at nice 0).

    .venv/bin/python benchmarks/soak.py [--minutes 10] [--warmup 20] [--no-priorities]
Targets: late_fraction < 0.001, rss_growth < 0.05 (the largest relative growth of any process),
dropped == 0.
"""

from __future__ import annotations

import argparse
import statistics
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


RSS_PERIOD_S = 10.0
RSS_WINDOW = 3      # samples at each end: a process's RSS churns by a few % from one sample to the next


def rss_growth(samples: list[dict[str, int]]) -> dict[str, float]:
    """Per process: the median RSS of the last :data:`RSS_WINDOW` samples over that of the first
    ones, minus 1 (two single readings would measure the churn of buffers, not a trend)."""
    k = max(1, min(RSS_WINDOW, len(samples) // 2))
    growth = {}
    for name in samples[0]:
        first = statistics.median(s[name] for s in samples[:k])
        last = statistics.median(s[name] for s in samples[-k:])
        if first:
            growth[name] = (last - first) / first
    return growth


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
            def launch(group: str, service_args: list[str]):
                nice = priorities.get(group, 0) if not args.no_priorities else 0
                return start_service(service_args, endpoint, wrap=["nice", "-n", str(nice)] if nice else None)

            procs = {"recorder": launch("recorder", ["record", str(recording)]),
                     "controller": launch("controller", ["controller", "--clock", "realtime"])}
            procs.update({f"agent-{a}": launch("agents", ["agent", "--axis", a]) for a in AXES})
            procs["job"] = launch("job", ["job", "peg-in-hole", "--cycles", "0"])
            procs["sim"] = launch("sim", ["sim", "--scene", "peg_in_hole", "--clock", "realtime"])
            try:
                time.sleep(args.warmup)  # a benchmark's warm-up, not a test waiting for an event
                with lock:
                    start = {name: msg for name, msg in health.items()}
                samples = []    # RSS of every process every RSS_PERIOD_S (a benchmark's clock)
                t_end = time.monotonic() + args.minutes * 60
                while True:
                    samples.append({name: rss_bytes(p.pid) for name, p in procs.items()})
                    if time.monotonic() >= t_end:
                        break
                    time.sleep(min(RSS_PERIOD_S, max(0.0, t_end - time.monotonic())))
                with lock:
                    end = {name: msg for name, msg in health.items()}
            finally:
                stop_services(list(procs.values()))
    steps = end["sim"].stamp.step - start["sim"].stamp.step
    late = end["sim"].late - start["sim"].late
    growth = rss_growth(samples)
    rss1 = samples[-1]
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
        "rss_mb_range": {k: [round(min(s[k] for s in samples) / 2**20, 1),
                             round(max(s[k] for s in samples) / 2**20, 1)] for k in rss1},
        "dropped": dropped,
        "targets": {"late_fraction": 0.001, "rss_growth": 0.05, "dropped": 0},
    }
    report(figures)


if __name__ == "__main__":
    main()
