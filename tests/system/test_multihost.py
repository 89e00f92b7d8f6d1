"""Three test hosts made of Linux network namespaces: the router in h1, sim + controller in h2, the
six agents + job in h3, every service given only the router's address.

h1 is the hub: one veth pair h1<->h2 (10.200.12.0/24) and one h1<->h3 (10.200.13.0/24); h1
forwards between the two (a routed LAN, as between machines: peers that learn each other's
addresses from the router's gossip may then connect directly); there is no default route anywhere.
The addresses exist only on veths inside the namespaces this test makes (and removes).

A lockstep peg-in-hole trial must succeed; then h3's link is cut for 2 s: the
controller (watched by a probe in h2) must fall back to safe weights, the robot must stay within its
joint limits, and the agents and the job must be back (fresh weights, job targets) once the link
returns.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time

import pytest
import yaml
from stack_helpers import REPO, ServiceProcess

from services.common.bus import ENV_CONNECT, ENV_LISTEN
from services.common.config import CONFIG_ENV_VAR, DEFAULT_CONFIG_PATH
from services.common.keys import AXES

PORT = 7447  # the namespaces are fresh: nothing else listens there
OUTAGE_S = 2.0
H1_H2 = ("10.200.12.1", "10.200.12.2")
H1_H3 = ("10.200.13.1", "10.200.13.2")

PROBE = r'''
import json, os, sys, threading
import xml.etree.ElementTree as ET
import numpy as np
from a3cqp.v1 import control_pb2, job_pb2, state_pb2
from services.common.bus import Bus
from services.common.config import load_config
from services.common.robot_description import build_urdf_text

cfg = load_config()
limits = [(float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
          for j in ET.fromstring(build_urdf_text(cfg.robot)).iter("joint") if j.get("type") == "revolute"]
q_lo, q_hi = np.array([lim[0] for lim in limits]), np.array([lim[1] for lim in limits])
dq_max, tau_max = np.array(cfg.robot.dq_max), np.array(cfg.robot.tau_max)
lock = threading.Lock()
worst = {"dq": 0.0, "tau": 0.0, "q_out": 0.0, "job_step": -1, "safe": None}

def say(**kw):
    with lock:
        print(json.dumps(kw), flush=True)

def on_joints(m, _k):
    q, dq = np.array(m.q), np.array(m.dq)
    with lock:
        worst["dq"] = max(worst["dq"], float(np.max(np.abs(dq) / dq_max)))
        worst["q_out"] = max(worst["q_out"], float(np.max(np.maximum(q_lo - q, q - q_hi))))

def on_status(m, _k):
    with lock:
        worst["tau"] = max(worst["tau"], float(np.max(np.abs(np.array(m.tau)) / tau_max)))
        changed = m.safe_weights != worst["safe"]
        worst["safe"] = m.safe_weights
        snap = dict(worst)
    if changed or m.stamp.step % 100 == 0:
        say(status=m.stamp.step, **snap)

def on_target(m, _k):
    with lock:
        worst["job_step"] = max(worst["job_step"], m.stamp.step)

def on_event(m, _k):
    say(event=job_pb2.JobEvent.Kind.Name(m.kind), phase=m.phase)

stop = threading.Event()
with Bus("probe", cfg, health=False) as bus:
    bus.subscribe(bus.keys.joints, state_pb2.JointState, on_joints)
    bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, on_status)
    bus.subscribe(bus.keys.job_target, job_pb2.JobTarget, on_target)
    bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
    bus.watch_alive(lambda name, up: say(alive=name, up=up))
    say(probe="ready")
    for _ in sys.stdin:
        pass
'''


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


def ip_available() -> str | None:
    """None if `ip netns` works here, else why not (installs Debian's iproute2 if `ip` is missing)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None and shutil.which("apt-get"):
        subprocess.run("apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "
                       "iproute2", shell=True, capture_output=True, timeout=300)
    if shutil.which("ip") is None:
        return "`ip` (Debian's iproute2) is not installed and could not be installed"
    probe = f"a3cqp-probe-{os.getpid()}"
    result = ip("netns", "add", probe, check=False)
    if result.returncode != 0:
        return f"the kernel refuses network namespaces: ip netns add: {result.stderr.strip()}"
    ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """h1 (router hub), h2, h3: namespaces and veth pairs, all removed by :meth:`remove`."""

    def __init__(self):
        tag = os.getpid() % 100000
        self.ns = {h: f"a3cqp{tag}{h}" for h in ("h1", "h2", "h3")}
        self.h3_link = f"a3v{tag}c"  # h3's end of the h1<->h3 pair
        self.made: list[str] = []

    def make(self) -> None:
        tag = os.getpid() % 100000
        for ns in self.ns.values():
            ip("netns", "add", ns)
            self.made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        for peer, (hub_ip, peer_ip), a, b in (
                ("h2", H1_H2, f"a3v{tag}a", f"a3v{tag}b"), ("h3", H1_H3, f"a3v{tag}d", self.h3_link)):
            # Both ends created directly inside the namespaces: nothing appears in the host's own.
            ip("-n", self.ns["h1"], "link", "add", a, "type", "veth", "peer", "name", b,
               "netns", self.ns[peer])
            ip("-n", self.ns["h1"], "addr", "add", f"{hub_ip}/24", "dev", a)
            ip("-n", self.ns[peer], "addr", "add", f"{peer_ip}/24", "dev", b)
            ip("-n", self.ns["h1"], "link", "set", a, "up")
            ip("-n", self.ns[peer], "link", "set", b, "up")
            # h1 routes between the two test subnets (and nowhere else: no default route).
            ip("-n", self.ns[peer], "route", "add", "10.200.0.0/16", "via", hub_ip)
        self.exec("h1", "sysctl", "-qw", "net.ipv4.ip_forward=1")

    def exec(self, host: str, *cmd: str) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.ns[host], *cmd], capture_output=True,
                              text=True, timeout=20)

    def remove(self) -> None:
        for ns in reversed(self.made):
            for pid in ip("netns", "pids", ns, check=False).stdout.split():
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            ip("netns", "del", ns, check=False)
        self.made.clear()


class NsProcess(ServiceProcess):
    """``a3cqp <args>`` (or ``python <script>``) inside a namespace, in its own process group."""

    def __init__(self, ns: str, args: list[str], env: dict, script: str | None = None):
        self.args = args
        self.lines: list[str] = []
        self._line_event = threading.Condition()
        self._log = None
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **env}
        target = [script] if script else ["-m", "services.cli", *args]
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *target], cwd=REPO,
                                     env=full_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     stdin=subprocess.PIPE, start_new_session=True)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def records(self, start: int = 0) -> list[dict]:
        with self._line_event:
            lines = list(self.lines[start:])
        return [json.loads(ln) for ln in lines if ln.startswith("{")]

    def wait_for(self, predicate, start: int = 0, timeout: float = 30.0) -> dict:
        """The first JSON record after line ``start`` for which ``predicate`` holds."""
        deadline = time.monotonic() + timeout
        with self._line_event:
            while True:
                for ln in self.lines[start:]:
                    if ln.startswith("{") and predicate(rec := json.loads(ln)):
                        return rec
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.proc.poll() is not None:
                    raise AssertionError(f"probe: no matching record in {timeout:.0f} s; output:\n"
                                         + "\n".join(self.lines[-40:]))
                self._line_event.wait(min(remaining, 0.5))


@pytest.fixture
def hosts():
    reason = ip_available()
    if reason:
        pytest.skip(reason)
    made = Hosts()
    try:
        made.make()
        yield made
    finally:
        made.remove()
    leftover = set(ip("netns", "list", check=False).stdout.split()) & set(made.ns.values())
    assert not leftover, f"namespaces left behind: {leftover}"


def test_three_hosts_trial_then_link_cut_falls_back_and_recovers(hosts, tmp_path):
    ns = hosts.ns
    # No way out of the test network: no default route in any of the three hosts.
    for host in ns:
        routes = hosts.exec(host, "ip", "route").stdout
        assert "default" not in routes and all(r.startswith("10.200.") for r in routes.splitlines()), routes
        assert hosts.exec(host, "ip", "route", "get", "1.1.1.1").returncode != 0

    # Short lockstep waits, so that a 2 s outage makes the agents' answers stale (50 steps).
    config = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    config.setdefault("clock", {})["lockstep_timeout_s"] = 0.1
    config_path = tmp_path / "a3cqp.yaml"
    config_path.write_text(yaml.safe_dump(config))
    router_ep = {"h2": f"tcp/{H1_H2[0]}:{PORT}", "h3": f"tcp/{H1_H3[0]}:{PORT}"}

    def env(host: str) -> dict:
        own = H1_H2[1] if host == "h2" else H1_H3[1]
        return {ENV_CONNECT: router_ep[host], ENV_LISTEN: f"tcp/{own}:0",
                CONFIG_ENV_VAR: str(config_path)}

    procs: list[NsProcess] = []

    def start(host: str, args: list[str], script: str | None = None) -> NsProcess:
        proc = NsProcess(ns[host], args, env(host) if host != "h1" else {
            ENV_LISTEN: f"tcp/{H1_H2[0]}:{PORT},tcp/{H1_H3[0]}:{PORT}", CONFIG_ENV_VAR: str(config_path)},
            script)
        procs.append(proc)
        return proc

    probe_py = tmp_path / "probe.py"
    probe_py.write_text(PROBE)
    try:
        start("h1", ["router"]).wait_for_line("listening on", timeout=30)
        probe = start("h2", ["probe"], script=str(probe_py))
        probe.wait_for(lambda r: r.get("probe") == "ready", timeout=60)
        controller = start("h2", ["controller"])
        agents = [start("h3", ["agent", "--axis", axis]) for axis in AXES]
        job = start("h3", ["job", "peg-in-hole", "--cycles", "1"])
        controller.wait_for_line("controller: lockstep", timeout=90)
        for proc in agents:
            proc.wait_for_line("policy", timeout=90)
        job.wait_for_line("waiting for", timeout=90)
        # The controller must see all of h3's services through the router before the sim starts.
        for name in [f"agent-{a}" for a in AXES] + ["job"]:
            probe.wait_for(lambda r, n=name: r.get("alive") == n and r.get("up"), timeout=30)
        start("h2", ["sim", "--scene", "peg_in_hole"])

        success = probe.wait_for(lambda r: r.get("event") in ("SUCCESS", "FAILURE"), timeout=100)
        assert success["event"] == "SUCCESS", probe.records()
        settled = probe.wait_for(lambda r: "status" in r and r["safe"] is False, timeout=20)

        # Cut h3 (agents + job) off for 2 s.
        mark = len(probe.lines)
        cut_at = time.monotonic()
        ip("-n", ns["h3"], "link", "set", hosts.h3_link, "down")
        fallback = None
        try:
            try:
                fallback = probe.wait_for(lambda r: "status" in r and r["safe"] is True, start=mark,
                                          timeout=OUTAGE_S)
            except AssertionError:
                pass  # not yet: on a loaded machine the lockstep timeouts add up slowly
            threading.Event().wait(max(0.0, OUTAGE_S - (time.monotonic() - cut_at)))  # the outage
        finally:
            ip("-n", ns["h3"], "link", "set", hosts.h3_link, "up")
            # A link going down takes its gateway routes with it: restore h3's, as a host's
            # network configuration would when the cable is back.
            ip("-n", ns["h3"], "route", "replace", "10.200.0.0/16", "via", H1_H3[0])
        if fallback is None:  # steps of the outage the controller is still working through
            fallback = probe.wait_for(lambda r: "status" in r and r["safe"] is True, start=mark,
                                      timeout=3.0)
        assert fallback["status"] > settled["status"]

        # Back: fresh answers from all six agents (safe weights off again) and new job targets.
        back_mark = len(probe.lines)
        back = probe.wait_for(lambda r: "status" in r and r["safe"] is False, start=back_mark, timeout=40)
        later = probe.wait_for(lambda r: "status" in r and r["job_step"] > back["status"],
                               start=back_mark, timeout=40)
        last = probe.wait_for(lambda r: "status" in r and r["status"] > later["status"] and not r["safe"],
                              start=back_mark, timeout=20)
        for proc in procs:
            assert proc.proc.poll() is None, f"{proc.args} exited:\n{proc.output[-3000:]}"

        assert last["q_out"] <= 0.0, f"a joint left its range by {last['q_out']:.4f} rad"
        assert last["dq"] <= 1.0, f"joint speed reached {last['dq']:.2f} x dq_max"
        assert last["tau"] <= 1.0 + 1e-6, f"commanded torque reached {last['tau']:.2f} x tau_max"
    finally:
        for proc in reversed(procs):
            if proc.proc.stdin:
                proc.proc.stdin.close()
            proc.stop()
