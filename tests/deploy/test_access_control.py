"""The secured profile: a real router with user/password authentication and the ACL of
deploy/secure on a free loopback port; services and probes are Zenoh clients with per-role
credentials."""

from __future__ import annotations

import importlib.util
import json
import threading
import time

import pytest
import zenoh
from stack_helpers import REPO

from a3cqp.v1 import control_pb2, health_pb2, job_pb2, state_pb2
from services.common.bus import ENV_LISTEN, ENV_MODE, ENV_PASSWORD, ENV_USER, Bus
from services.common.config import load_config
from services.common.keys import AXES
from services.common.net import loopback_endpoint
from services.launcher.compose import load_compose

_spec = importlib.util.spec_from_file_location("secure_config", REPO / "deploy/secure/secure_config.py")
secure_config = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(secure_config)

CONNECT_LIMIT_S = 10.0


def client_config(endpoint: str, creds: tuple[str, str] | None, mode: str = "client") -> zenoh.Config:
    conf = {"mode": mode, "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}}}
    if mode == "peer":
        conf["listen"] = {"endpoints": ["tcp/127.0.0.1:0"]}
    if creds is not None:
        conf["transport"] = {"auth": {"usrpwd": {"user": creds[0], "password": creds[1]}}}
    return zenoh.Config.from_json5(json.dumps(conf))


def role_env(creds: dict, role: str) -> dict[str, str]:
    user, password = creds[role]
    return {ENV_MODE: "client", ENV_USER: user, ENV_PASSWORD: password}


class SecureRouter:
    def __init__(self, endpoint: str, creds: dict, cfg):
        self.endpoint, self.creds, self.cfg = endpoint, creds, cfg

    def bus(self, monkeypatch, role: str, service: str, **kwargs) -> Bus:
        """A Bus in this test process with ``role``'s credentials (client mode)."""
        for name, value in role_env(self.creds, role).items():
            monkeypatch.setenv(name, value)
        return Bus(service, self.cfg, mode="client", connect=[self.endpoint], **kwargs)


@pytest.fixture
def secure(tmp_path, services):
    creds = secure_config.write_secure_config(tmp_path / "secure")
    endpoint = loopback_endpoint()
    proc = services.start(["router", "--access", str(tmp_path / "secure/access.json")], endpoint,
                          env={ENV_LISTEN: endpoint})
    proc.wait_for_line("listening on", timeout=30)
    # The router prints that line once its session is open: the monitor connects at once.
    zenoh.open(client_config(endpoint, creds["monitor"])).close()
    return SecureRouter(endpoint, creds, load_config(overrides={"bus": {"router_endpoint": endpoint}}))


def test_every_subject_names_its_users():
    """A subject without attributes is a catch-all that voids per-user policies: none allowed."""
    acl = secure_config.access_control()
    assert acl["default_permission"] == "deny"
    for subject in acl["subjects"]:
        assert subject.get("usernames"), subject
        assert set(subject) == {"id", "usernames"}, subject
    put_rules = [r for r in acl["rules"] if "put" in r["messages"] and "ingress" in r["flows"]]
    torque = [r["id"] for r in put_rules if any(k.endswith("/cmd/torque") for k in r["key_exprs"])]
    assert torque == ["publish-controller"]
    assert not any(k in ("**", "a3cqp/**", "a3cqp/*/**") for r in put_rules for k in r["key_exprs"])


def test_secure_compose_gives_each_service_its_role():
    env = {"SECURE_DIR": "/x", **{f"A3CQP_PASSWORD_{r.upper()}": f"pw-{r}" for r in secure_config.ROLES}}
    specs = {s.name: s for s in load_compose(REPO / "deploy/compose.secure.yaml",
                                             profiles=("operator", "record"), base_env=env)}
    assert specs["router"].command == ["a3cqp", "router", "--access", "/x/access.json"]
    users = {secure_config.username(r): r for r in secure_config.ROLES}
    for name, spec in specs.items():
        if name == "router":
            continue
        role = users[spec.environment[ENV_USER]]
        assert spec.environment[ENV_PASSWORD] == f"pw-{role}", name
        assert spec.environment[ENV_MODE] == "client", name  # peers would bypass the router's ACL
    assert {users[s.environment[ENV_USER]] for n, s in specs.items() if n != "router"} == \
        set(secure_config.ROLES) - {"monitor"}


def test_session_without_valid_credentials_cannot_connect_or_receive(secure, monkeypatch):
    for creds in (None, (secure.creds["operator"][0], "wrong-password"), ("intruder", "x")):
        started = time.monotonic()
        with pytest.raises(zenoh.ZError):
            zenoh.open(client_config(secure.endpoint, creds))
        assert time.monotonic() - started < CONNECT_LIMIT_S

    # A peer opens without a router, but the router refuses its link: it never gets any data.
    intruder = zenoh.open(client_config(secure.endpoint, None, mode="peer"))
    seen_by_intruder, seen_by_monitor = [], threading.Event()
    key = "a3cqp/panda/health/controller"
    try:
        intruder.declare_subscriber("a3cqp/**", lambda s: seen_by_intruder.append(str(s.key_expr)))
        with secure.bus(monkeypatch, "monitor", "probe", health=False) as monitor, \
                secure.bus(monkeypatch, "controller", "controller-probe", health=False) as ctrl:
            monitor.subscribe_raw(key, lambda _k, _d: seen_by_monitor.set())
            pub = ctrl.publisher(key)
            deadline = time.monotonic() + 10
            while not seen_by_monitor.wait(0.02) and time.monotonic() < deadline:
                pub.put(health_pb2.Health(service="controller"))
            assert seen_by_monitor.is_set(), "the authenticated monitor got nothing"
            pub.put(health_pb2.Health(service="controller"))
    finally:
        intruder.close()
    assert seen_by_intruder == []


def test_other_role_cannot_move_the_robot(secure, services, monkeypatch):
    cmd_key = "received/a3cqp/panda/cmd/torque"
    joints, sim_health = [], []
    step_moved, health_seen = threading.Event(), threading.Condition()

    def on_joints(msg, _k):
        joints.append(msg.stamp.step)
        if msg.stamp.step > 0:
            step_moved.set()

    def on_health(msg, _k):
        with health_seen:
            sim_health.append(msg)
            health_seen.notify_all()

    def wait_health(count: int, timeout: float = 10.0) -> health_pb2.Health:
        with health_seen:
            assert health_seen.wait_for(lambda: len(sim_health) >= count, timeout), "no sim health"
            return sim_health[-1]

    torque_seen_by_controller_role = []
    with secure.bus(monkeypatch, "monitor", "probe", health=False) as monitor, \
            secure.bus(monkeypatch, "operator", "operator-probe", health=False) as operator, \
            secure.bus(monkeypatch, "controller", "controller-probe", health=False) as ctrl:
        monitor.subscribe(monitor.keys.joints, state_pb2.JointState, on_joints)
        monitor.subscribe(monitor.keys.health("sim"), health_pb2.Health, on_health)
        ctrl.subscribe_raw(ctrl.keys.cmd_torque, lambda k, _d: torque_seen_by_controller_role.append(k))
        sim = services.start(["sim", "--scene", "peg_in_hole"], secure.endpoint,
                             env=role_env(secure.creds, "sim"))
        wait_health(1, timeout=60)
        assert joints and max(joints) == 0, joints  # lockstep: waiting for the torque of step 0

        command = control_pb2.TorqueCommand(tau=[0.0] * 7)
        command.stamp.step = 0
        forged = operator.publisher(operator.keys.cmd_torque)
        for _ in range(50):
            forged.put(command)
        before = len(sim_health)
        health = wait_health(before + 2)  # two more health periods after the forged commands
        assert health.counters.get(cmd_key, 0) == 0, dict(health.counters)
        assert not step_moved.is_set() and max(joints) == 0
        assert torque_seen_by_controller_role == []

        genuine = ctrl.publisher(ctrl.keys.cmd_torque)
        genuine.put(command)
        assert step_moved.wait(10), "the controller role's command did not reach the sim"
        health = wait_health(len(sim_health) + 1)
        assert health.counters.get(cmd_key, 0) >= 1, dict(health.counters)
        assert torque_seen_by_controller_role  # the subscriber path itself works
        assert sim.proc.poll() is None


def test_secured_stack_runs_a_peg_in_hole_trial(secure, services, monkeypatch):
    env = lambda role: role_env(secure.creds, role)  # noqa: E731
    events, done = [], threading.Event()

    def on_event(msg, _key):
        events.append(msg)
        if msg.kind in (job_pb2.JobEvent.SUCCESS, job_pb2.JobEvent.FAILURE):
            done.set()

    with secure.bus(monkeypatch, "monitor", "probe", health=False) as bus:
        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
        ep = secure.endpoint
        procs = [(services.start(["controller"], ep, env("controller")), "controller: lockstep")]
        procs += [(services.start(["agent", "--axis", a], ep, env("agents")), "policy") for a in AXES]
        procs.append((services.start(["job", "peg-in-hole", "--cycles", "1"], ep, env("job")),
                      "waiting for"))
        for proc, line in procs:
            proc.wait_for_line(line, timeout=120)
        services.start(["sim", "--scene", "peg_in_hole"], ep, env("sim"))
        assert done.wait(180), f"no success/failure event; events: {[e.phase for e in events]}"
    kinds = [job_pb2.JobEvent.Kind.Name(e.kind) for e in events]
    assert "SUCCESS" in kinds, kinds
