"""Fault injection on the whole stack: SIGKILL services in the middle of a run."""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import yaml
from stack_helpers import REPO, start_stack

from a3cqp.v1 import control_pb2, job_pb2, state_pb2
from services.common.bus import Bus
from services.common.config import CONFIG_ENV_VAR


def kill(proc) -> None:
    os.killpg(proc.proc.pid, signal.SIGKILL)
    proc.proc.wait(10)


def test_killing_all_agents_falls_back_to_safe_weights_within_limits(stack_cfg, router, services):
    tau_max = np.asarray(stack_cfg.robot.tau_max)
    statuses, torques, insert = [], [], threading.Event()
    after_kill = threading.Event()
    safe_after_kill = threading.Condition()

    def on_status(msg, _k):
        if after_kill.is_set():
            with safe_after_kill:
                statuses.append(msg)
                safe_after_kill.notify_all()

    def on_torque(msg, _k):
        if after_kill.is_set():
            with safe_after_kill:
                torques.append(np.array(msg.tau))

    def on_event(msg, _k):
        if msg.kind == job_pb2.JobEvent.PHASE and msg.phase == "insert":
            insert.set()

    with Bus("test-probe", stack_cfg, health=False) as bus:
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, on_status)
        bus.subscribe(bus.keys.cmd_torque, control_pb2.TorqueCommand, on_torque)
        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
        procs = start_stack(services, router, ["peg-in-hole", "--cycles", "1"], "peg_in_hole")
        assert insert.wait(120), "the job never reached the insert phase"
        agents = [p for p in procs if p.args[0] == "agent"]
        assert len(agents) == 6
        after_kill.set()
        for proc in agents:
            kill(proc)
        with safe_after_kill:
            assert safe_after_kill.wait_for(
                lambda: sum(s.safe_weights for s in statuses) >= 50, 60), \
                f"no 0.5 s (50 statuses) on safe weights after the kill ({len(statuses)} statuses)"
            seen, commanded = list(statuses), list(torques)
    controller = next(p for p in procs if p.args[0] == "controller")
    assert controller.proc.poll() is None, controller.output[-3000:]
    first_safe = next(i for i, s in enumerate(seen) if s.safe_weights)
    assert all(s.safe_weights for s in seen[first_safe:]), "safe weights dropped with no agent alive"
    assert len(commanded) >= 10 * (len(seen) - 2)  # every step's command (a status covers 10)
    for tau in commanded:
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= tau_max + 1e-9), tau
    for status in seen:
        w = np.asarray(status.weights_local).reshape(6, 3)
        assert np.all(w >= -1e-9) and np.allclose(w.sum(axis=1), 1.0, atol=1e-6), w


def test_killing_the_controller_in_realtime_brakes_within_10_ms(tmp_path, stack_cfg, router, services):
    config = yaml.safe_load((REPO / "services/common/a3cqp.yaml").read_text())
    config["clock"]["mode"] = "realtime"
    path = tmp_path / "realtime.yaml"
    path.write_text(yaml.safe_dump(config))
    env = {CONFIG_ENV_VAR: str(path)}
    driven, seen = threading.Event(), threading.Condition()
    state = {"killed": False, "last_command": -1, "braked": []}  # braked: states after the kill

    def on_command(msg, _k):
        with seen:
            state["last_command"] = max(state["last_command"], msg.stamp.step)

    def on_joints(msg, _k):
        if not msg.braking and msg.stamp.step > 200:
            driven.set()
        if state["killed"] and msg.braking:
            with seen:
                state["braked"].append(msg.stamp.step)
                seen.notify_all()

    def braked_since_last_command(steps: int) -> bool:
        return any(step >= state["last_command"] + steps for step in state["braked"])

    with Bus("test-probe", stack_cfg, health=False) as bus:
        bus.subscribe(bus.keys.cmd_torque, control_pb2.TorqueCommand, on_command)
        bus.subscribe(bus.keys.joints, state_pb2.JointState, on_joints)
        controller = services.start(["controller"], router, env)
        controller.wait_for_line("controller:", timeout=120)
        sim = services.start(["sim", "--scene", "peg_in_hole"], router, env)
        assert driven.wait(120), "the controller never drove the realtime sim"
        state["killed"] = True
        kill(controller)
        with seen:  # 50 steps braked past the last command: every command sent has arrived by then
            assert seen.wait_for(lambda: braked_since_last_command(50), 10), \
                "the sim never braked after the controller died"
            last_command = state["last_command"]
            brake_step = min(step for step in state["braked"] if step > last_command)
    # hold_steps of held commands, then the brake: within 10 ms of sim time of the last command.
    # Counted from the controller's last command, in sim steps: how late this probe sees the
    # states on a loaded machine does not enter it.
    delay_ms = (brake_step - last_command) * stack_cfg.clock.dt * 1e3
    print(f"controller's last command for step {last_command}: braking {delay_ms:.0f} ms of sim time later")
    assert "realtime" in sim.output or "realtime" in controller.output, sim.output[-2000:]
    assert delay_ms <= 10.0 + stack_cfg.clock.dt * 1e3, delay_ms
