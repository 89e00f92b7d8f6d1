"""What the user's stack costs: `a3cqp up` on the peg job, lean, with the dashboard, with the recorder.

Each variant is a real ``a3cqp up`` (deploy/compose.yaml, lockstep, the job cycling with the
operator's hand) on a free loopback router port:

- ``lean``: router, sim, controller, six agents, job, operator (the loop and what drives it);
- ``dashboard``: lean + the Viser dashboard, with a headless Chromium showing it (the browser runs
  at nice 19 and its CPU is reported apart: a user's browser usually runs elsewhere);
- ``dashboard_unwatched``: the same dashboard with nobody looking at it;
- ``recorder``: lean + the recorder of ``--profile record`` (every key, the 1 kHz ones included).

Variants alternate ``--repeats`` times, so that the machine's drift hits them alike. Per run, over
``--window`` simulated seconds after ``--warmup`` (both counted on the simulator's health): the
loop's steps per wall second, and the CPU time (user + system, from /proc) of every process of the
stack divided by the steps taken (``cpu_us_per_step``, also per service). The cost of the dashboard
and of the recorder is the share of the lean stack's steps per second they take away (medians of
side-by-side ratios).

    .venv/bin/python benchmarks/stack_cost.py [--repeats 2] [--window 10] [--variants lean,dashboard,...]
Targets: dashboard_cost <= 0.15, recorder_cost <= 0.30 (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from _common import REPO, report

sys.path.insert(0, str(REPO / "tests"))

from a3cqp.v1 import health_pb2  # noqa: E402
from services.common.bus import Bus  # noqa: E402
from services.common.config import load_config  # noqa: E402
from services.common.net import free_tcp_port  # noqa: E402

LEAN = ["router", "sim", "controller", "agents", "job", "operator"]
VARIANTS = {"lean": (LEAN, ()), "dashboard": (LEAN + ["dashboard"], ()),
            "dashboard_unwatched": (LEAN + ["dashboard"], ()),
            "recorder": (LEAN + ["recorder"], ("record",))}
TICK_S = os.sysconf("SC_CLK_TCK")


def _children() -> dict[int, int]:
    """pid -> parent pid of every process on the machine."""
    parents = {}
    for entry in os.scandir("/proc"):
        if entry.name.isdigit():
            try:
                stat = Path(entry.path, "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat[stat.rindex(")") + 2:].split()[1])
    return parents


def _cpu_s(pid: int) -> float:
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / TICK_S  # utime + stime


def _service(pid: int) -> str:
    """The service a process of the stack runs, from its command line (``agent-x``, ``router``, …)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    argv = [a.decode(errors="replace") for a in argv if a]
    if "services.cli" not in argv:
        return Path(argv[0]).name if argv else "?"
    rest = argv[argv.index("services.cli") + 1:]
    while rest and rest[0].startswith("--"):  # global options and their values
        rest = rest[2:] if rest[0] in ("--log-level", "--config") else rest[1:]
    name = rest[0] if rest else "?"
    if name == "agent" and "--axis" in rest:
        return f"agent-{rest[rest.index('--axis') + 1]}"
    return name


def cpu_by_service(root: int, exclude: set[int]) -> dict[str, float]:
    """CPU seconds so far of each process under ``root`` (``root`` included), by service."""
    parents = _children()
    tree, frontier = {root}, [root]
    while frontier:
        pid = frontier.pop()
        for child, parent in parents.items():
            if parent == pid and child not in tree and child not in exclude:
                tree.add(child)
                frontier.append(child)
    cpu: dict[str, float] = {}
    for pid in tree:
        try:
            name = "launcher" if pid == root else _service(pid)
            cpu[name] = cpu.get(name, 0.0) + _cpu_s(pid)
        except OSError:
            continue
    return cpu


class SimClock:
    """The simulator's step, read from its 1 Hz health (no probe on the 1 kHz keys)."""

    def __init__(self, bus: Bus):
        self.cond = threading.Condition()
        self.last: tuple[float, int] | None = None
        bus.subscribe(bus.keys.health("sim"), health_pb2.Health, self._on_health)

    def _on_health(self, msg, _key) -> None:
        with self.cond:
            self.last = (time.perf_counter(), msg.stamp.step)
            self.cond.notify_all()

    def wait_step(self, step: int, timeout: float) -> tuple[float, int]:
        """The first health at or past ``step``."""
        with self.cond:
            if not self.cond.wait_for(lambda: self.last is not None and self.last[1] >= step, timeout):
                raise RuntimeError(f"the simulator did not reach step {step} in {timeout:.0f} s "
                                   f"(last health: {self.last})")
            return self.last


def run_variant(name: str, warmup_s: float, window_s: float) -> dict:
    services, profiles = VARIANTS[name]
    router = f"tcp/127.0.0.1:{free_tcp_port()}"
    port = free_tcp_port()
    cfg = load_config(overrides={"bus": {"router_endpoint": router}})
    steps_per_s = 1.0 / cfg.clock.dt
    with tempfile.TemporaryDirectory(prefix="a3cqp-stack-cost-") as tmp:
        command = [sys.executable, "-m", "services.cli", "--log-level", "WARNING", "up", "--quiet",
                   "--router", router, "--run-dir", tmp, "--set", f"DASHBOARD_PORT={port}",
                   "--set", f"RECORDING={tmp}/recording.mcap"]
        command += [a for p in profiles for a in ("--profile", p)] + services
        up = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              start_new_session=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        browser = None
        bus = None
        try:
            _wait_listening(router, up, 60)  # `a3cqp up` starts the router before anything connects
            bus = Bus("bench-stack-cost", cfg, health=False, announce=False)
            clock = SimClock(bus)
            _, first = clock.wait_step(1, 240)
            if name == "dashboard":  # (dashboard_unwatched: the same server, no browser on it)
                browser = _open_dashboard(bus, port)
            exclude = {browser.proc.pid} if browser else set()
            _, start = clock.wait_step(first + int(warmup_s * steps_per_s), 600)
            t0, start = clock.wait_step(start + 1, 30)
            cpu0 = cpu_by_service(up.pid, exclude)
            browser_cpu0 = _cpu_tree(browser.proc.pid) if browser else 0.0
            t1, end = clock.wait_step(start + int(window_s * steps_per_s), 900)
            cpu1 = cpu_by_service(up.pid, exclude)
            browser_cpu = (_cpu_tree(browser.proc.pid) - browser_cpu0) if browser else 0.0
        finally:
            if browser is not None:
                browser.close()
            if bus is not None:
                bus.close()
            if up.poll() is None:
                os.killpg(up.pid, signal.SIGINT)
                try:
                    up.wait(60)
                except subprocess.TimeoutExpired:
                    os.killpg(up.pid, signal.SIGKILL)
                    up.wait(10)
    steps = end - start
    per_service = {s: round((cpu1[s] - cpu0.get(s, 0.0)) / steps * 1e6, 1) for s in cpu1}
    return {"variant": name, "steps": steps, "steps_per_s": round(steps / (t1 - t0), 1),
            "cpu_us_per_step": round(sum(per_service.values()), 1),
            "cpu_us_per_step_by_service": dict(sorted(per_service.items(), key=lambda kv: -kv[1])),
            "browser_cpu_us_per_step": round(browser_cpu / steps * 1e6, 1)}


def _open_dashboard(bus: Bus, port: int):
    """A headless Chromium (nice 19) showing the dashboard once it is alive and serving."""
    from dashboard.cdp_browser import Browser

    alive = threading.Event()
    bus.watch_alive(lambda name, up: up and name == "dashboard" and alive.set())
    if not alive.wait(240):
        raise RuntimeError("the dashboard did not come up")
    browser = Browser(f"http://127.0.0.1:{port}")
    os.setpriority(os.PRIO_PGRP, browser.proc.pid, 19)
    try:
        browser.wait_js("document.body.innerText.includes('services up')", 120, "the dashboard")
    except BaseException:
        browser.close()
        raise
    return browser


def _wait_listening(endpoint: str, up: subprocess.Popen, timeout: float) -> None:
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if up.poll() is not None:
            raise RuntimeError(f"a3cqp up exited ({up.returncode}): {up.stderr.read().decode()[-2000:]}")
        with socket.socket() as s:
            s.settimeout(1.0)
            if s.connect_ex((host, int(port))) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"the router did not listen on {endpoint} within {timeout:.0f} s")


def _cpu_tree(root: int) -> float:
    return sum(cpu_by_service(root, set()).values())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--warmup", type=float, default=3.0, help="simulated seconds before measuring")
    parser.add_argument("--window", type=float, default=10.0, help="simulated seconds measured")
    parser.add_argument("--variants", default="lean,dashboard,dashboard_unwatched,recorder")
    args = parser.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = set(variants) - set(VARIANTS)
    if unknown or "lean" not in variants:
        parser.error(f"--variants: lean and any of {sorted(VARIANTS)}; unknown: {sorted(unknown)}")
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for i in range(args.repeats):
        for v in variants:
            result = run_variant(v, args.warmup, args.window)
            runs[v].append(result)
            print(f"repeat {i + 1} {v:>9}: {result['steps_per_s']:7.1f} steps/s, "
                  f"{result['cpu_us_per_step']:7.1f} us CPU per step "
                  f"{result['cpu_us_per_step_by_service']}"
                  + (f", browser {result['browser_cpu_us_per_step']} us" if v == "dashboard" else ""),
                  flush=True)
    figures: dict = {}
    for v in variants:
        figures[f"{v}_steps_per_s"] = round(statistics.median(r["steps_per_s"] for r in runs[v]), 1)
        figures[f"{v}_cpu_us_per_step"] = round(statistics.median(r["cpu_us_per_step"] for r in runs[v]), 1)
        figures[f"{v}_realtime_factor"] = round(figures[f"{v}_steps_per_s"] / 1000.0, 3)
    for v in variants:
        figures[f"{v}_cpu_us_per_step_by_service"] = runs[v][-1]["cpu_us_per_step_by_service"]
    if "dashboard" in variants:
        figures["browser_cpu_us_per_step"] = statistics.median(r["browser_cpu_us_per_step"]
                                                               for r in runs["dashboard"])
    for v in variants:
        if v != "lean":
            pairs = zip(runs[v], runs["lean"], strict=True)
            ratios = [r["steps_per_s"] / lo["steps_per_s"] for r, lo in pairs]
            figures[f"{v}_cost"] = round(1.0 - statistics.median(ratios), 3)
    figures.update({"repeats": args.repeats, "window_sim_s": args.window, "target_dashboard_cost": 0.15,
                    "target_recorder_cost": 0.30})
    report(figures)


if __name__ == "__main__":
    main()
