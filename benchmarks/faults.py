"""Fault injection on the whole stack, every service on both jobs.

For each job (peg-in-hole, polishing) one stack runs under ``a3cqp up`` (deploy/compose.yaml with
the recorder, the dashboard and the operator's scenario looped); in its busy phase (insertion,
polishing) each service in turn is SIGKILLed: one agent, all six, the operator, the job, the
dashboard, the recorder, the controller and the router.  The launcher restarts it
(``restart: on-failure``, 1 s backoff).  Per fault the table says how long the system took to
notice (the liveliness token gone; for the controller also the first sim step it braked, counted
from its last command: +1 in lockstep), to get it back (the launcher's restart to its token,
target <= 2 s, beside the same service's cold start as the stack came up: on 2 shared cores under a
lockstep run that is CPU-bound) and to use it again (kill to fresh weights, new targets, pushes,
commands, every service reachable through the router alone); whether the joint position, speed and
torque limits and ``robot.tcp_speed_max`` held and the weights ramped smoothly to the safe ones;
what was lost; how the job went on.  One more row kills the controller of a realtime run (router,
sim, controller): the sim must brake within 10 ms of sim time.

Each fault meets the steady state of a running stack: every service has its warm standby ready
(``a3cqp up`` keeps one beside each service it restarts: imported and prepared, waiting), so the
rejoin is the standby's take-over, beside the cold start (a fresh process as the stack came up);
``worst_rejoin_over_cold_start`` is the largest ratio of the two over the rows (target <= 1.2).

    .venv/bin/python benchmarks/faults.py [--jobs peg-in-hole,polishing] [--faults agent,job,...]
                                          [--clock lockstep|realtime] [--out runs/faults.md]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import tempfile
from pathlib import Path

from _common import REPO, report

sys.path.insert(0, str(REPO / "tests"))

from fault_harness import (  # noqa: E402
    FAULTS,
    JOBS,
    REJOIN_S,
    LauncherStack,
    markdown_table,
    realtime_controller_fault,
    recording_gap,
    run_fault,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", default=",".join(JOBS))
    parser.add_argument("--faults", default=",".join(FAULTS))
    parser.add_argument("--clock", default="lockstep", choices=("lockstep", "realtime"))
    parser.add_argument("--out", type=Path, default=REPO / "runs" / "faults.md")
    args = parser.parse_args()
    started, load_before = datetime.datetime.now(), os.getloadavg()[0]
    results = []
    with tempfile.TemporaryDirectory(prefix="a3cqp-faults-") as tmp:
        for job in args.jobs.split(","):
            with LauncherStack(Path(tmp) / job, job, config={"clock": {"mode": args.clock}}) as stack:
                stack.start()
                for fault in args.faults.split(","):
                    res = run_fault(stack, fault)
                    print(f"{job:>12} {fault:<10} {res.summary()}", flush=True)
                    results.append(res)
            recording_gap(stack, results)
        results.append(realtime_controller_fault(Path(tmp) / "realtime"))
        print(f"{'realtime':>12} controller {results[-1].summary()}", flush=True)
    table = markdown_table(results)
    print(table)
    ok = [r for r in results if r.ok]
    rejoins = [r.rejoin_s for r in results if r.rejoin_s is not None]
    ratios = [r.rejoin_s / r.cold_s for r in results if r.rejoin_s and r.cold_s]
    brakes: dict[str, int] = {}
    for r in results:
        if r.brake_steps is not None:
            brakes[r.clock] = max(brakes.get(r.clock, 0), r.brake_steps)
    figures = {
        "faults": len(results),
        "recovered": len(ok),
        "limits_respected": all(r.worst.respected() for r in results),
        "max_detect_ms": round(1e3 * max(r.detect_s or 0.0 for r in results), 1),
        "rejoin_within_2s": sum(v <= REJOIN_S for v in rejoins),
        "median_rejoin_s": round(statistics.median(rejoins), 2) if rejoins else None,
        "median_rejoin_over_cold_start": round(statistics.median(ratios), 2) if ratios else None,
        "worst_rejoin_over_cold_start": round(max(ratios), 2) if ratios else None,
        "max_recover_s": round(max(r.recover_s or 0.0 for r in results), 2),
        "lockstep_brake_step": brakes.get("lockstep"),
        "realtime_brake_step": brakes.get("realtime"),
        "job_failures": sum(r.job_after.startswith("failed") for r in results),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("# Fault injection (benchmarks/faults.py)\n\n" + conditions(started, load_before)
                        + "\n\n" + table + "\n\n```json\n" + json.dumps(figures) + "\n```\n")
    print(f"table written to {args.out}")
    report(figures)
    return 0 if len(ok) == len(results) else 1


def conditions(started: datetime.datetime, load_before: float) -> str:
    """The machine the figures come from, for the table's header."""
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor() or "?")
    minutes = (datetime.datetime.now() - started).total_seconds() / 60
    return (f"Run {started:%Y-%m-%d %H:%M} for {minutes:.0f} min: {os.cpu_count()} cores ({cpu}), "
            f"Python {platform.python_version()}, load average {load_before:.2f} before the run and "
            f"{os.getloadavg()[0]:.2f} after it; `a3cqp up` with its warm standbys.")


if __name__ == "__main__":
    sys.exit(main())
