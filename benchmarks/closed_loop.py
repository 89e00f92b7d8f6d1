"""The closed loop as separate processes over Zenoh: sim + controller + six agents + job.

Lockstep: ``--sim-seconds`` of simulated time (default 10) as fast as the machine allows; the
real-time factor is simulated seconds per wall second, read from the simulator's health (no probe
on the 1 kHz keys).  Realtime: ``--realtime-seconds`` (default 60) paced at 1 kHz; the late-step
fraction is the simulator's ``late`` counter over its steps.

``--hosts netns`` adds the lockstep run across hosts made of Linux network namespaces
(tests/netns_helpers.py, root): the router in h1, sim + controller (and this measurement) in h2,
the six agents + job in h3, each leaf behind its own veth pair to the router's namespace. Local
and netns runs alternate ``--repeats`` times; the figures are medians, the ratio the median of the
side-by-side ratios netns / local.

    .venv/bin/python benchmarks/closed_loop.py [--sim-seconds 10] [--realtime-seconds 60]
    .venv/bin/python benchmarks/closed_loop.py --hosts netns --skip-realtime [--repeats 2]
Targets: realtime_factor >= 3 (lockstep), late_fraction < 0.001 (realtime).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import threading
import time

from _common import REPO, report, router_process, start_service, stop_services

sys.path.insert(0, str(REPO / "tests"))

from netns_helpers import Hosts, netns_unavailable  # noqa: E402

from a3cqp.v1 import health_pb2  # noqa: E402
from services.common.bus import ENV_CONNECT, ENV_LISTEN, Bus, env_list  # noqa: E402
from services.common.config import load_config  # noqa: E402
from services.common.keys import AXES  # noqa: E402

EDGE = ("agent", "job")  # what runs on the edge host in --hosts netns


def run(endpoint: str, clock: str, seconds: float, wall_limit: float, edge_ns: str | None = None) -> dict:
    """One run; with ``edge_ns`` the agents and the job start in that namespace (host h3)."""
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

    def launch(args: list[str]):
        if edge_ns is None or args[0] not in EDGE:
            return start_service(args, endpoint)
        edge_env = {ENV_CONNECT: Hosts.router_endpoint("h3"), ENV_LISTEN: f"tcp/{Hosts.address('h3')}:0"}
        return start_service(args, endpoint, wrap=["ip", "netns", "exec", edge_ns], env=edge_env)

    bus.watch_alive(on_alive)
    bus.subscribe(bus.keys.health("sim"), health_pb2.Health, on_health)
    procs = [launch(["controller", "--clock", clock])]
    procs += [launch(["agent", "--axis", a]) for a in AXES]
    procs.append(launch(["job", "peg-in-hole", "--cycles", "0"]))
    try:
        if not ready.wait(180):
            exited = {" ".join(p.args[-4:]): p.returncode for p in procs if p.poll() is not None}
            raise RuntimeError(f"services did not come up: {sorted(names - alive)}; exited: {exited}")
        procs.append(launch(["sim", "--scene", "peg_in_hole", "--clock", clock]))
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


def run_netns(hosts: Hosts, seconds: float) -> dict:
    """A lockstep run measured from inside h2 (this script again, ``--edge-ns``): the machine's
    own namespace has no link to the test hosts."""
    command = [sys.executable, __file__, "--edge-ns", hosts.ns["h3"], "--sim-seconds", str(seconds)]
    result = subprocess.run(hosts.command("h2", command), cwd=REPO, env={**os.environ, **hosts.env("h2")},
                            stdout=subprocess.PIPE, text=True, timeout=900)
    if result.returncode != 0:
        raise RuntimeError(f"the run in h2 failed ({result.returncode}): {result.stdout[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def lockstep_figures(run_result: dict) -> dict:
    return {"realtime_factor": round(run_result["sim_s"] / run_result["wall_s"], 3),
            "lockstep_steps_per_s": round(run_result["steps"] / run_result["wall_s"], 1),
            "lockstep_sim_s": round(run_result["sim_s"], 2), "lockstep_complete": run_result["complete"]}


def compare_hosts(args) -> dict:
    """Local and netns lockstep runs, alternating; medians and the netns / local ratio."""
    reason = netns_unavailable()
    local, netns = [], []
    with contextlib.ExitStack() as stack:
        hosts = stack.enter_context(Hosts()) if reason is None else None
        if hosts is not None:
            router = start_service(["router"], hosts.router_listen(), wrap=hosts.command("h1", []),
                                   env=hosts.env("h1"))
            stack.callback(stop_services, [router])  # before the namespaces go
        for i in range(args.repeats):
            with router_process() as endpoint:
                local.append(lockstep_figures(run(endpoint, "lockstep", args.sim_seconds, wall_limit=600)))
            print(f"repeat {i + 1}: local {local[-1]['realtime_factor']}x", flush=True)
            if hosts is not None:
                netns.append(lockstep_figures(run_netns(hosts, args.sim_seconds)))
                print(f"repeat {i + 1}: netns {netns[-1]['realtime_factor']}x", flush=True)

    def median(runs, key):
        return round(statistics.median(r[key] for r in runs), 3)

    figures = {"realtime_factor": median(local, "realtime_factor"),
               "lockstep_steps_per_s": median(local, "lockstep_steps_per_s"),
               "lockstep_sim_s": local[0]["lockstep_sim_s"],
               "lockstep_complete": all(r["lockstep_complete"] for r in local),
               "local_realtime_factors": [r["realtime_factor"] for r in local]}
    if not netns:
        print(f"netns skipped: {reason}", flush=True)
        return {**figures, "netns_skipped": reason}
    ratios = [n["realtime_factor"] / lo["realtime_factor"] for lo, n in zip(local, netns, strict=True)]
    return {**figures, "netns_realtime_factor": median(netns, "realtime_factor"),
            "netns_lockstep_steps_per_s": median(netns, "lockstep_steps_per_s"),
            "netns_complete": all(r["lockstep_complete"] for r in netns),
            "netns_realtime_factors": [r["realtime_factor"] for r in netns],
            "ratio_netns_vs_local": round(statistics.median(ratios), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=10.0)
    parser.add_argument("--realtime-seconds", type=float, default=60.0)
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument("--hosts", choices=("local", "netns"), default="local",
                        help="netns: also the lockstep run with the agents + job on another "
                             "(network namespace) host, side by side with the local one (root)")
    parser.add_argument("--repeats", type=int, default=2, help="with --hosts netns: local/netns pairs")
    parser.add_argument("--edge-ns", help=argparse.SUPPRESS)  # internal: the run inside h2
    args = parser.parse_args()
    if args.edge_ns:
        (endpoint,) = env_list(ENV_CONNECT)
        print(json.dumps(run(endpoint, "lockstep", args.sim_seconds, wall_limit=600, edge_ns=args.edge_ns)))
        return
    figures = {}
    if args.hosts == "netns":
        figures.update(compare_hosts(args))
    else:
        with router_process() as endpoint:
            figures.update(lockstep_figures(run(endpoint, "lockstep", args.sim_seconds, wall_limit=600)))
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
