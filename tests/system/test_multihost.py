"""Three test hosts made of Linux network namespaces (tests/netns_helpers.py): the router in h1,
sim + controller in h2, and in h3 `a3cqp up --hosts edge` with the six agents, the job and the
recorder, every service given only the router's address. h3's launcher does not start the
controller its agents depend on: it runs on host robot, so it waits for its liveliness token over
the bus.

A lockstep peg-in-hole trial must succeed; then h3's link is cut for 2 s: the controller (watched
by a probe in h2) must fall back to safe weights, the robot must stay within its joint limits, and
the agents, the job and the recorder must be back (fresh weights, job targets, the agents' traffic
in the recording) once the link returns, with no edge service restarted. The h3 recorder records
``agent/**`` only: see :func:`check_recording`. Every namespace the test made is gone afterwards.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter

import pytest
import yaml
from netns_helpers import Hosts, netns_unavailable
from stack_helpers import REPO, ServiceProcess

from a3cqp.v1 import agent_pb2
from services.common.bus import ENV_CONNECT
from services.common.config import CONFIG_ENV_VAR, DEFAULT_CONFIG_PATH
from services.common.keys import AXES, Keys
from services.recorder.mcapio import ReadResult, iter_records

OUTAGE_S = 2.0
EDGE = [f"agent-{a}" for a in AXES] + ["job", "recorder"]  # the liveliness tokens of h3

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


class NsProcess(ServiceProcess):
    """``a3cqp <args>`` (or ``python <script>``) inside a namespace, in its own process group."""

    def __init__(self, hosts: Hosts, host: str, args: list[str], env: dict, script: str | None = None):
        self.args = args
        self.lines: list[str] = []
        self._line_event = threading.Condition()
        self._log = None
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **env}
        target = [script] if script else ["-m", "services.cli", *args]
        self.proc = subprocess.Popen(hosts.command(host, [sys.executable, *target]), cwd=REPO,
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
    reason = netns_unavailable()
    if reason:
        pytest.skip(reason)
    made = Hosts()
    with made:
        yield made
    assert not made.leftover(), f"namespaces left behind: {made.leftover()}"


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
    recording = tmp_path / "h3.mcap"
    procs: list[NsProcess] = []

    def start(host: str, args: list[str], script: str | None = None) -> NsProcess:
        proc = NsProcess(hosts, host, args, {**hosts.env(host), CONFIG_ENV_VAR: str(config_path)}, script)
        procs.append(proc)
        return proc

    probe_py = tmp_path / "probe.py"
    probe_py.write_text(PROBE)
    try:
        start("h1", ["router"]).wait_for_line("listening on", timeout=30)
        probe = start("h2", ["probe"], script=str(probe_py))
        probe.wait_for(lambda r: r.get("probe") == "ready", timeout=60)
        start("h2", ["controller"]).wait_for_line("controller: lockstep", timeout=90)
        # h3 is an edge host: its launcher gets the router's address by --connect only (no
        # A3CQP_CONNECT), and waits for the controller of host robot instead of starting it.
        edge = NsProcess(hosts, "h3", [
            "--config", str(config_path), "up", "--hosts", "edge", "agents", "job", "recorder",
            "--profile", "record", "--connect", hosts.router_endpoint("h3"),
            "--listen", f"tcp/{hosts.address('h3')}:0", "--set", "CYCLES=1",
            "--set", f"RECORDING={recording}", "--set", "RECORD_KEYS=agent/**",
            "--run-dir", str(tmp_path / "h3-stack")],
            {k: v for k, v in hosts.env("h3").items() if k != ENV_CONNECT})
        procs.append(edge)
        edge.wait_for_line("alive on host robot", timeout=60, count=2)  # the router, the controller
        ready = edge.wait_for_line("services healthy", timeout=240)
        assert "8 services healthy (2 on other hosts alive)" in ready, edge.output[-3000:]
        # The controller must see all of h3's services through the router before the sim starts.
        for name in EDGE:
            probe.wait_for(lambda r, n=name: r.get("alive") == n and r.get("up"), timeout=30)
        start("h2", ["sim", "--scene", "peg_in_hole"])

        success = probe.wait_for(lambda r: r.get("event") in ("SUCCESS", "FAILURE"), timeout=100)
        assert success["event"] == "SUCCESS", probe.records()
        settled = probe.wait_for(lambda r: "status" in r and r["safe"] is False, timeout=20)

        # Cut h3 (agents, job, recorder) off for 2 s.
        mark = len(probe.lines)
        cut_at = time.monotonic()
        hosts.set_link("h3", up=False)
        fallback = None
        try:
            try:
                fallback = probe.wait_for(lambda r: "status" in r and r["safe"] is True, start=mark,
                                          timeout=OUTAGE_S)
            except AssertionError:
                pass  # not yet: on a loaded machine the lockstep timeouts add up slowly
            threading.Event().wait(max(0.0, OUTAGE_S - (time.monotonic() - cut_at)))  # the outage
        finally:
            hosts.set_link("h3", up=True)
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
        state = json.loads((tmp_path / "h3-stack" / "state.json").read_text())["services"]
        assert not {n: s["restarts"] for n, s in state.items() if s["restarts"]}, "an edge service restarted"

        assert last["q_out"] <= 0.0, f"a joint left its range by {last['q_out']:.4f} rad"
        assert last["dq"] <= 1.0, f"joint speed reached {last['dq']:.2f} x dq_max"
        assert last["tau"] <= 1.0 + 1e-6, f"commanded torque reached {last['tau']:.2f} x tau_max"

        # The recorder in h3 closes its file cleanly, with what crossed the link before and after the cut.
        assert edge.stop(timeout=60) == 0, edge.output[-3000:]
        check_recording(recording, after_step=back["status"])
    finally:
        for proc in reversed(procs):
            if proc.proc.stdin:
                proc.proc.stdin.close()
            proc.stop()


def check_recording(path, after_step: int) -> None:
    """The agents' traffic (what crosses into h3, 100 Hz each way) recorded before and after the cut.

    Only ``agent/**``: the 1 kHz publishers use Zenoh's BLOCK congestion control, so a subscriber
    of them behind a cut link (a recorder of everything) stalls the 1 kHz loop (docs/deployment.md).
    """
    keys = Keys()
    result = ReadResult()
    topics: Counter = Counter()
    obs_steps = []
    for msg in iter_records(path, result):
        topics[msg.topic] += 1
        if msg.topic == keys.agent_obs:
            obs_steps.append(agent_pb2.AgentObservation.FromString(msg.data).stamp.step)
    assert result.summary and not result.truncated, result.reason
    assert set(topics) == {keys.agent_obs, *map(keys.agent_out, AXES)}, dict(topics)
    assert min(topics.values()) > 100, dict(topics)
    assert max(obs_steps) > after_step, "nothing recorded after the link came back"
