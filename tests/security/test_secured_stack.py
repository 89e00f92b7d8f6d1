"""The secured profile with the real services: the simulator refuses torque from any identity
but the controller's (its counters and its step say so), and a whole lockstep peg-in-hole trial
runs over mutual TLS, every process with its own identity."""

from __future__ import annotations

import threading

from a3cqp.v1 import control_pb2, health_pb2, job_pb2, state_pb2
from services.common.bus import ENV_MODE, Bus
from services.common.config import load_config
from services.common.identity import ENV_IDENTITY
from services.common.keys import AXES

CMD_RECEIVED = "received/a3cqp/panda/cmd/torque"


def env_of(secure_router, service: str) -> dict[str, str]:
    return {ENV_MODE: "client", ENV_IDENTITY: str(secure_router.folder(service))}


def bus_as(secure_router, monkeypatch, identity: str, service: str) -> Bus:
    for name, value in env_of(secure_router, identity).items():
        monkeypatch.setenv(name, value)
    cfg = load_config(overrides={"bus": {"router_endpoint": secure_router.endpoint}})
    return Bus(service, cfg, health=False, announce=False, mode="client",
               connect=[secure_router.endpoint])


def test_only_the_controller_moves_the_simulated_robot(secure_router, services, monkeypatch):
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

    with bus_as(secure_router, monkeypatch, "recorder", "recorder") as watcher, \
            bus_as(secure_router, monkeypatch, "agent-x", "agent-x") as agent, \
            bus_as(secure_router, monkeypatch, "controller", "controller") as ctrl:
        watcher.subscribe(watcher.keys.joints, state_pb2.JointState, on_joints)
        watcher.subscribe(watcher.keys.health("sim"), health_pb2.Health, on_health)
        sim = services.start(["sim", "--scene", "peg_in_hole"], secure_router.endpoint,
                             env=env_of(secure_router, "sim"))
        wait_health(1, timeout=60)
        assert joints and max(joints) == 0, joints  # lockstep: waiting for the torque of step 0

        command = control_pb2.TorqueCommand(tau=[0.0] * 7)
        command.stamp.step = 0
        forgers = [watcher.publisher(watcher.keys.cmd_torque), agent.publisher(agent.keys.cmd_torque)]
        for _ in range(25):
            for forged in forgers:
                forged.put(command)
        health = wait_health(len(sim_health) + 2)  # two health periods after the forged commands
        assert health.counters.get(CMD_RECEIVED, 0) == 0, dict(health.counters)
        assert not step_moved.is_set() and max(joints) == 0

        ctrl.publisher(ctrl.keys.cmd_torque).put(command)
        assert step_moved.wait(10), "the controller's command did not reach the sim"
        health = wait_health(len(sim_health) + 1)
        assert health.counters.get(CMD_RECEIVED, 0) >= 1, dict(health.counters)
        assert sim.proc.poll() is None


def test_secured_stack_runs_a_peg_in_hole_trial_over_tls(secure_router, services, monkeypatch):
    events, done = [], threading.Event()

    def on_event(msg, _key):
        events.append(msg)
        if msg.kind in (job_pb2.JobEvent.SUCCESS, job_pb2.JobEvent.FAILURE):
            done.set()

    ep = secure_router.endpoint
    with bus_as(secure_router, monkeypatch, "dashboard", "dashboard") as bus:
        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
        procs = [(services.start(["controller"], ep, env_of(secure_router, "controller")),
                  "controller: lockstep")]
        procs += [(services.start(["agent", "--axis", a], ep, env_of(secure_router, f"agent-{a}")),
                   "policy") for a in AXES]
        procs.append((services.start(["job", "peg-in-hole", "--cycles", "1"], ep,
                                     env_of(secure_router, "job")), "waiting for"))
        for proc, line in procs:
            proc.wait_for_line(line, timeout=120)
        services.start(["sim", "--scene", "peg_in_hole"], ep, env_of(secure_router, "sim"))
        assert done.wait(180), f"no success/failure event; events: {[e.phase for e in events]}"
    kinds = [job_pb2.JobEvent.Kind.Name(e.kind) for e in events]
    assert "SUCCESS" in kinds, kinds
