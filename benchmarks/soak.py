"""Soak: the full stack in realtime for ``--minutes`` (default 10), recorder included.

Reports the simulator's late-step fraction, every service's rejected samples, the recorder's drops,
the CPU each process used (in % of one core, and the whole stack's share of the machine) and the
resident memory of each process, sampled every 5 s after a warm-up.

Memory growth is the trend of those samples over the run (a Theil-Sen line: the median slope of all
pairs of samples, times the run's length, over the median RSS), not the difference of two
readings.  In realtime the recorder's RSS swings by 10-20 MB from one sample to the next and the
job's jumps by ~10 MB for a few seconds now and then: two single readings would measure where each
swing happened to be, a leak shows as a trend.  The medians of the first and last three samples
are reported beside it.  The same trend is taken of what each service's health says its allocators
hold (``memory/malloc_mb``: glibc's bytes in use; ``memory/py_blocks``: Python's blocks), which a
leak raises and the allocator's churn does not (``malloc_growth``, ``py_blocks_growth``).

Each process runs at the priority ``a3cqp up`` gives it (``cpu_shares`` of ``deploy/compose.yaml``
as a nice value; ``--no-priorities``: all at nice 0).

    .venv/bin/python benchmarks/soak.py [--minutes 10] [--warmup 120] [--no-priorities] [--out runs/soak]

``--out`` writes every sample (``samples.csv``) and a plot of each process's RSS over time
(``rss.png``).  The warm-up is long because the recorder's RSS climbs for its first ~2 minutes
while the allocator's pools fill (measured in process: flat at 108-112 MB from 110 s to 360 s, with
3-6 MB traced by Python throughout), and a trend started inside that climb would report it.
Targets: late_fraction < 0.001, rss_growth < 0.05 (the largest relative growth of any process),
dropped == 0.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from _common import report, router_process, start_service, stop_services

from a3cqp.v1 import health_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.keys import AXES
from services.common.memory import rss_bytes
from services.launcher.compose import load_compose


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


SAMPLE_PERIOD_S = 5.0
END_WINDOW = 3      # samples at each end for the start and end medians


def trend_growth(times: list[float], values: list[float]) -> float:
    """Relative growth over the run of the Theil-Sen line through ``(times, values)``: the median
    of the slopes between all pairs of samples, times the time spanned, over the median value.
    A swing up and down (an allocator's churn) moves it little; a steady climb does."""
    t, v = np.asarray(times, float), np.asarray(values, float)
    i, j = np.triu_indices(len(t), k=1)
    keep = t[j] > t[i]
    if not keep.any():
        return 0.0
    slope = float(np.median((v[j] - v[i])[keep] / (t[j] - t[i])[keep]))
    return float(slope * (t[-1] - t[0]) / np.median(v))


def end_medians(samples: list[dict[str, int]], name: str) -> tuple[float, float]:
    """The median of the first and of the last :data:`END_WINDOW` samples of one process."""
    k = max(1, min(END_WINDOW, len(samples) // 2))
    return (statistics.median(s[name] for s in samples[:k]),
            statistics.median(s[name] for s in samples[-k:]))


def sample_run(procs: dict, health: dict, lock: threading.Lock, minutes: float) -> list[dict]:
    """Every :data:`SAMPLE_PERIOD_S` (a benchmark's clock) until ``minutes`` have passed: the time,
    each process's RSS and CPU seconds, and the levels of its latest health (memory, backlog)."""
    samples = []
    t0 = time.monotonic()
    t_end = t0 + minutes * 60
    while True:
        with lock:
            levels = {name: dict(health[name].levels) for name in procs if name in health}
        samples.append({"t": time.monotonic() - t0,
                        "rss": {name: rss_bytes(p.pid) for name, p in procs.items()},
                        "cpu": {name: cpu_seconds(p.pid) for name, p in procs.items()},
                        "levels": levels})
        if time.monotonic() >= t_end:
            return samples
        time.sleep(min(SAMPLE_PERIOD_S, max(0.0, t_end - time.monotonic())))


def backlog(sample: dict) -> float:
    """The recorder's queue backlog in one sample (0 before its first health)."""
    return sample["levels"].get("recorder", {}).get("backlog", 0.0)


def level_growth(samples: list[dict], level: str) -> dict[str, float]:
    """The trend growth of one health level, per service that reported it in every sample."""
    names = [n for n in samples[0]["rss"] if all(level in s["levels"].get(n, {}) for s in samples)]
    times = [s["t"] for s in samples]
    return {n: round(trend_growth(times, [s["levels"][n][level] for s in samples]), 4) for n in names}


def memory_figures(samples: list[dict]) -> dict:
    rss = [s["rss"] for s in samples]
    times = [s["t"] for s in samples]
    names = list(rss[0])
    growth = {name: trend_growth(times, [r[name] for r in rss]) for name in names}
    mb = 2 ** -20
    return {
        "rss_growth": round(float(max(growth.values())), 4),
        "rss_growth_by_process": {k: round(float(v), 4) for k, v in growth.items()},
        "malloc_growth": level_growth(samples, "memory/malloc_mb"),
        "py_blocks_growth": level_growth(samples, "memory/py_blocks"),
        "rss_mb_start_end": {k: [round(v * mb, 1) for v in end_medians(rss, k)] for k in names},
        "rss_mb_range": {k: [round(min(r[k] for r in rss) * mb, 1), round(max(r[k] for r in rss) * mb, 1)]
                         for k in names},
        "recorder_backlog_max": int(max(backlog(s) for s in samples)),
    }


def cpu_figures(samples: list[dict]) -> dict:
    span = samples[-1]["t"] - samples[0]["t"]
    percent = {k: 100 * (samples[-1]["cpu"][k] - samples[0]["cpu"][k]) / span for k in samples[0]["cpu"]}
    return {"cpu_percent_by_process": {k: round(v, 1) for k, v in percent.items()},
            "cpu_share_of_machine": round(sum(percent.values()) / (100 * os.cpu_count()), 3)}


def write_samples(samples: list[dict], out: Path) -> None:
    """``samples.csv`` (time, then RSS in MB and CPU seconds per process) and ``rss.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    names = list(samples[0]["rss"])
    lines = [",".join(["t_s", *(f"rss_mb_{n}" for n in names), *(f"cpu_s_{n}" for n in names), "backlog"])]
    lines += [",".join([f"{s['t']:.1f}", *(f"{s['rss'][n] / 2**20:.2f}" for n in names),
                        *(f"{s['cpu'][n]:.2f}" for n in names), f"{backlog(s):.0f}"]) for s in samples]
    (out / "samples.csv").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(9, 5))
    t = [s["t"] / 60 for s in samples]
    for n in names:
        ax.plot(t, [s["rss"][n] / 2**20 for s in samples], label=n)
    ax.set(xlabel="minutes after the warm-up", ylabel="RSS [MB]", title="soak: resident memory per process")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "rss.png", dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--warmup", type=float, default=120.0, help="seconds before the first sample")
    parser.add_argument("--out", type=Path, help="folder for samples.csv and rss.png")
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
                    start = dict(health)
                samples = sample_run(procs, health, lock, args.minutes)
                with lock:
                    end = dict(health)
            finally:
                stop_services(list(procs.values()))
    if args.out:
        write_samples(samples, args.out)
    steps = end["sim"].stamp.step - start["sim"].stamp.step
    late = end["sim"].late - start["sim"].late
    rejected = {name: end[name].rejected - start.get(name, end[name]).rejected for name in end}
    recorder = end.get("recorder")
    dropped = sum(v for k, v in recorder.counters.items() if k.startswith("dropped/")) if recorder else None
    report({
        "minutes": args.minutes, "sim_steps": steps, "priorities": not args.no_priorities,
        "late_fraction": round(late / max(steps, 1), 5),
        "rejected": sum(rejected.values()),
        **memory_figures(samples),
        **cpu_figures(samples),
        "dropped": dropped,
        "targets": {"late_fraction": 0.001, "rss_growth": 0.05, "dropped": 0},
    })


if __name__ == "__main__":
    main()
