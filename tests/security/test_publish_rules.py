"""Publishing as an attacker: an identity puts on keys that are not its own. Each refusal is
asserted after a positive control from the same session, sent after the refused put, arrived
through the same router."""

from __future__ import annotations

from probes import Inbox, deliver, settle

PANDA = "a3cqp/panda"


def test_agent_cannot_publish_on_another_axis(connect):
    controller, agent_y = connect("controller"), connect("agent-y")
    inbox = Inbox()
    controller.declare_subscriber(f"{PANDA}/agent/*/out", inbox)
    own, other = f"{PANDA}/agent/y/out", f"{PANDA}/agent/x/out"

    def send():
        agent_y.put(other, b"forged")
        agent_y.put(own, b"genuine")

    deliver(send, inbox, own)
    settle(inbox, own)
    assert not inbox.has(other), "agent-y's put on agent/x/out reached the controller"


def test_controller_cannot_command_another_robot(connect):
    panda_ctrl, ur5_ctrl = connect("controller"), connect("controller", "ur5")
    panda_sim, ur5_sim = Inbox(), Inbox()
    connect("sim").declare_subscriber(f"{PANDA}/cmd/torque", panda_sim)
    connect("sim", "ur5").declare_subscriber("a3cqp/ur5/cmd/torque", ur5_sim)
    deliver(lambda: ur5_ctrl.put("a3cqp/ur5/cmd/torque", b"ur5's own"), ur5_sim, "a3cqp/ur5/cmd/torque")
    ur5_sim.keys.clear()

    def send():
        panda_ctrl.put("a3cqp/ur5/cmd/torque", b"forged")
        panda_ctrl.put(f"{PANDA}/cmd/torque", b"genuine")

    deliver(send, panda_sim, f"{PANDA}/cmd/torque")
    settle(panda_sim, f"{PANDA}/cmd/torque")
    assert ur5_sim.keys == [], "panda's controller commanded ur5"


def test_only_the_controller_commands_torque(connect):
    """The dashboard (web-facing), an agent and the monitor put cmd/torque: the sim gets none."""
    sim, sim_session = Inbox(), connect("sim")
    sim_session.declare_subscriber(f"{PANDA}/cmd/torque", sim)
    sim_session.declare_subscriber(f"{PANDA}/operator/wrench", sim)
    controller = connect("controller")
    deliver(lambda: controller.put(f"{PANDA}/cmd/torque", b"genuine"), sim, f"{PANDA}/cmd/torque")
    sim.keys.clear()
    dashboard, agent, monitor = connect("dashboard"), connect("agent-z"), connect("monitor")
    marker = f"{PANDA}/operator/wrench"

    def send():
        for session in (agent, monitor, dashboard):
            session.put(f"{PANDA}/cmd/torque", b"forged")
            session.delete(f"{PANDA}/cmd/torque")
        dashboard.put(marker, b"the dashboard's own key")

    deliver(send, sim, marker)
    settle(sim, marker)
    assert f"{PANDA}/cmd/torque" not in sim.keys


def test_health_and_state_are_not_forged(connect):
    """An agent publishes the sim's health and the joint state: refused; its own health passes."""
    monitor_inbox, state_inbox = Inbox(), Inbox()
    connect("monitor").declare_subscriber(f"{PANDA}/health/*", monitor_inbox)
    connect("controller").declare_subscriber(f"{PANDA}/state/joints", state_inbox)
    sim = connect("sim")
    deliver(lambda: sim.put(f"{PANDA}/state/joints", b"genuine"), state_inbox, f"{PANDA}/state/joints")
    state_inbox.keys.clear()
    agent = connect("agent-x")
    own = f"{PANDA}/health/agent-x"

    def send():
        agent.put(f"{PANDA}/health/sim", b"forged")
        agent.put(f"{PANDA}/state/joints", b"forged")
        agent.put(own, b"genuine")

    deliver(send, monitor_inbox, own)
    settle(monitor_inbox, own)
    assert f"{PANDA}/health/sim" not in monitor_inbox.keys
    assert state_inbox.keys == []
