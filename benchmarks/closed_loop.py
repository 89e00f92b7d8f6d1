"""The closed loop as separate processes over Zenoh: sim + controller + six agents + job + operator.

The services of ``a3cqp up``'s lean stack (no dashboard, no recorder), the job cycling on the peg
with the operator's hand. Lockstep: ``--sim-seconds`` of simulated time (default 10) as fast as the
machine allows; the real-time factor is simulated seconds per wall second, read from the
simulator's health (no probe on the 1 kHz keys).  Realtime: ``--realtime-seconds`` (default 60)
paced at 1 kHz; the late-step fraction is the simulator's ``late`` counter over its steps.

Loop efficiency: the loop's own chain is the simulator's work per step and the controller's
(p50 of each, from their health: physics + sensing + publication; step + messages), plus one bus
round trip between two processes (``benchmarks/bus_rtt.py``'s project-layer p50, run right after
in the same invocation). ``loop_efficiency`` = chain / lockstep period (1 / steps per second): the
share of each period the chain explains; the rest is scheduling, the other processes and waiting.

``--secure`` adds the lockstep run on the secured profile (`a3cqp secure init`: every process a
Zenoh client of the router, over mutual TLS, with its own identity and the router's access
control) beside the plain one (peers) and plain clients (the same routing through the router,
without TLS and rules), alternated ``--repeats`` times; the ratios are medians of side-by-side
ratios to the plain run.

``--hosts netns`` adds the lockstep run across hosts made of Linux network namespaces
(tests/netns_helpers.py, root): the router in h1, sim + controller (and this measurement) in h2,
the six agents + job in h3, each leaf behind its own veth pair to the router's namespace. Local
and netns runs alternate ``--repeats`` times; the figures are medians, the ratio the median of the
side-by-side ratios netns / local.

    .venv/bin/python benchmarks/closed_loop.py [--sim-seconds 10] [--realtime-seconds 60]
    .venv/bin/python benchmarks/closed_loop.py --hosts netns --skip-realtime [--repeats 2]
    .venv/bin/python benchmarks/closed_loop.py --secure --skip-realtime [--repeats 2]
Targets: loop_efficiency >= 0.7 (lockstep), late_fraction < 0.001 (realtime, with cores to spare).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from _common import REPO, report, router_process, start_service, stop_services

sys.path.insert(0, str(REPO / "tests"))

from netns_helpers import Hosts, netns_unavailable  # noqa: E402

from a3cqp.v1 import health_pb2  # noqa: E402
from services.common.bus import ENV_CONNECT, ENV_LISTEN, ENV_MODE, Bus, env_list  # noqa: E402
from services.common.config import load_config  # noqa: E402
from services.common.identity import ENV_IDENTITY  # noqa: E402
from services.common.keys import AXES  # noqa: E402
from services.common.net import free_tcp_port  # noqa: E402
from services.security.setup import write_profile  # noqa: E402

EDGE = ("agent", "job")  # what runs on the edge host in --hosts netns


def _service_name(args: list[str]) -> str:
    return f"agent-{args[2]}" if args[0] == "agent" else args[0]


def run(endpoint: str, clock: str, seconds: float, wall_limit: float, edge_ns: str | None = None,
        service_env=None) -> dict:
    """One run; with ``edge_ns`` the agents and the job start in that namespace (host h3);
    ``service_env(name)`` adds to each service's environment (the secured profile's identity)."""
    cfg = load_config(overrides={"bus": {"router_endpoint": endpoint}})
    bus = Bus("bench-closed-loop", cfg, health=False, announce=False)
    alive, healths = set(), []
    ready = threading.Event()
    cond = threading.Condition()
    names = {"controller", "job", "operator", "sim"} | {f"agent-{a}" for a in AXES}

    def on_alive(name, up):
        (alive.add if up else alive.discard)(name)
        if names - {"sim"} <= alive:
            ready.set()

    def on_health(msg, _key):
        with cond:
            healths.append((time.perf_counter(), msg))
            cond.notify_all()

    controller_health = []

    def launch(args: list[str]):
        if service_env is not None:
            return start_service(args, endpoint, env=service_env(_service_name(args)))
        if edge_ns is None or args[0] not in EDGE:
            return start_service(args, endpoint)
        edge_env = {ENV_CONNECT: Hosts.router_endpoint("h3"), ENV_LISTEN: f"tcp/{Hosts.address('h3')}:0"}
        return start_service(args, endpoint, wrap=["ip", "netns", "exec", edge_ns], env=edge_env)

    bus.watch_alive(on_alive)
    bus.subscribe(bus.keys.health("sim"), health_pb2.Health, on_health)
    bus.subscribe(bus.keys.health("controller"), health_pb2.Health, lambda m, _k: controller_health.append(m))
    procs = [launch(["controller", "--clock", clock])]
    procs += [launch(["agent", "--axis", a]) for a in AXES]
    procs.append(launch(["job", "peg-in-hole", "--cycles", "0"]))
    procs.append(launch(["operator", "disengage"]))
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
                "sim_loop_p50_us": last.loop_p50_us, "sim_loop_p99_us": last.loop_p99_us,
                "controller_step_p50_us": controller_health[-1].loop_p50_us if controller_health else None}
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
            "lockstep_sim_s": round(run_result["sim_s"], 2), "lockstep_complete": run_result["complete"],
            "sim_work_p50_us": round(run_result["sim_loop_p50_us"], 1),
            "controller_step_p50_us": round(run_result["controller_step_p50_us"] or 0.0, 1)}


def bus_round_trip_us(pings: int) -> float:
    """The project layer's round-trip p50 between two processes (benchmarks/bus_rtt.py), now."""
    out = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bus_rtt.py"), "--pings", str(pings)],
                         cwd=REPO, stdout=subprocess.PIPE, text=True, timeout=600, check=True).stdout
    return float(json.loads(out.strip().splitlines()[-1])["p50_us"])


def efficiency_figures(lockstep: dict, rtt_us: float) -> dict:
    """The loop's own chain (sim work + controller step + one round trip) against the lockstep period."""
    chain = lockstep["sim_work_p50_us"] + lockstep["controller_step_p50_us"] + rtt_us
    period = 1e6 / lockstep["lockstep_steps_per_s"]
    return {"bus_rtt_p50_us": round(rtt_us, 1), "chain_us": round(chain, 1),
            "lockstep_period_us": round(period, 1), "loop_efficiency": round(chain / period, 3)}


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


@contextlib.contextmanager
def secure_router(profile):
    """A router of the secured profile in ``profile`` on a free loopback TLS port; yields it."""
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    proc = start_service(["router", "--access", str(profile / "router" / "access.json"),
                          "--listen", endpoint], endpoint)
    try:
        yield endpoint
    finally:
        stop_services([proc])


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)


def compare_secure(args) -> dict:
    """Lockstep plain (peers), plain clients and secured clients, side by side."""
    rtf = {"plain": [], "client": [], "secure": []}
    with tempfile.TemporaryDirectory(prefix="a3cqp-secure-") as tmp:
        profile = Path(tmp) / "secure"
        write_profile(profile, ["panda"], "tls", days=1)
        ident = lambda name: {ENV_MODE: "client", ENV_IDENTITY: str(profile / "panda" / name)}  # noqa: E731
        client = {ENV_MODE: "client"}
        for _ in range(args.repeats):
            with router_process() as endpoint:
                rtf["plain"].append(lockstep_figures(run(endpoint, "lockstep", args.sim_seconds, 600)))
            with router_process() as endpoint, _environment(client):
                rtf["client"].append(lockstep_figures(run(endpoint, "lockstep", args.sim_seconds, 600,
                                                          service_env=lambda _n: dict(client))))
            with secure_router(profile) as endpoint, _environment(ident("monitor")):
                # the router answers once it listens: a client waits bus.client_connect_timeout_s
                rtf["secure"].append(lockstep_figures(run(endpoint, "lockstep", args.sim_seconds, 600,
                                                          service_env=ident)))
    median = lambda runs: statistics.median(r["realtime_factor"] for r in runs)  # noqa: E731
    ratio = lambda name: statistics.median(  # noqa: E731
        s["realtime_factor"] / p["realtime_factor"] for s, p in zip(rtf[name], rtf["plain"], strict=True))
    return {"realtime_factor_plain": median(rtf["plain"]), "realtime_factor_client": median(rtf["client"]),
            "realtime_factor_secure": median(rtf["secure"]),
            "ratio_client_vs_plain": round(ratio("client"), 3),
            "ratio_secure_vs_plain": round(ratio("secure"), 3),
            "secure_runs_complete": all(r["lockstep_complete"] for r in rtf["secure"])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=10.0)
    parser.add_argument("--realtime-seconds", type=float, default=60.0)
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument("--hosts", choices=("local", "netns"), default="local",
                        help="netns: also the lockstep run with the agents + job on another "
                             "(network namespace) host, side by side with the local one (root)")
    parser.add_argument("--repeats", type=int, default=2,
                        help="with --hosts netns: local/netns pairs; with --secure: plain/secured sets")
    parser.add_argument("--secure", action="store_true",
                        help="also the lockstep run on the secured profile (mutual TLS, access control)")
    parser.add_argument("--rtt-pings", type=int, default=2000, help="round trips of the bus measurement")
    parser.add_argument("--edge-ns", help=argparse.SUPPRESS)  # internal: the run inside h2
    args = parser.parse_args()
    if args.edge_ns:
        (endpoint,) = env_list(ENV_CONNECT)
        print(json.dumps(run(endpoint, "lockstep", args.sim_seconds, wall_limit=600, edge_ns=args.edge_ns)))
        return
    figures = {}
    if args.hosts == "netns":
        figures.update(compare_hosts(args))
    elif args.secure:
        figures.update(compare_secure(args))
    else:
        with router_process() as endpoint:
            figures.update(lockstep_figures(run(endpoint, "lockstep", args.sim_seconds, wall_limit=600)))
        figures.update(efficiency_figures(figures, bus_round_trip_us(args.rtt_pings)))
    if not args.skip_realtime:
        with router_process() as endpoint:
            rt = run(endpoint, "realtime", args.realtime_seconds, wall_limit=args.realtime_seconds * 3)
            figures.update({"late_fraction": round(rt["late"] / max(rt["steps"], 1), 5),
                            "realtime_steps": rt["steps"],
                            "realtime_rate_hz": round(rt["steps"] / rt["wall_s"], 1)})
    figures.update({"target_loop_efficiency": 0.7, "target_late_fraction": 0.001})
    report(figures)


if __name__ == "__main__":
    main()
