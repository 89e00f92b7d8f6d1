"""Reading as an attacker: subscriptions to keys an identity may not read get nothing. The
forbidden subscriptions are declared first, an allowed one last on the same session; a sample on
the allowed key, published after the forbidden one by the same session, must arrive first."""

from __future__ import annotations

import pytest
from probes import Inbox, deliver, settle

PANDA = "a3cqp/panda"
WILDCARDS = ("**", "a3cqp/**", "a3cqp/*/**", f"{PANDA}/**", f"{PANDA}/cmd/*")


@pytest.mark.parametrize("reader,own", [("agent-x", "agent/obs"), ("operator", "controller/status"),
                                        ("dashboard", "controller/status"), ("job", "controller/status")])
def test_no_role_reads_the_whole_bus_nor_torque(connect, reader, own):
    controller, sim = connect("controller"), connect("sim")
    # the genuine reader of cmd/torque: the controller's puts are wanted, so they are sent
    sim_inbox = Inbox()
    sim.declare_subscriber(f"{PANDA}/cmd/torque", sim_inbox)
    deliver(lambda: controller.put(f"{PANDA}/cmd/torque", b"tau"), sim_inbox, f"{PANDA}/cmd/torque")

    session = connect(reader)
    stolen = Inbox()
    for expr in (*WILDCARDS, f"{PANDA}/cmd/torque", "a3cqp/ur5/**"):
        session.declare_subscriber(expr, stolen)
    allowed, marker = Inbox(), f"{PANDA}/{own}"
    session.declare_subscriber(marker, allowed)

    def send():
        controller.put(f"{PANDA}/cmd/torque", b"tau")
        controller.put(f"{PANDA}/agent/obs" if own != "agent/obs" else f"{PANDA}/controller/status", b"x")
        controller.put(marker, b"marker")

    deliver(send, allowed, marker)
    settle(allowed, marker)
    # The session hands a sample it may receive to each of its own matching subscribers (the
    # wildcards too): only the allowed key may show up there, nothing the router held back.
    assert set(stolen.keys) <= {marker}, f"{reader} read {sorted(set(stolen.keys))}"


def test_only_evaluation_reads_the_ground_truth(connect):
    sim = connect("sim")
    truth = f"{PANDA}/truth/peg_in_hole"
    recorder, dashboard, evaluation = Inbox(), Inbox(), Inbox()
    recorder_session = connect("recorder")
    recorder_session.declare_subscriber(f"{PANDA}/**", recorder)
    dashboard_session = connect("dashboard")
    dashboard_session.declare_subscriber(f"{PANDA}/truth/*", dashboard)
    dashboard_session.declare_subscriber(f"{PANDA}/state/scene", dashboard)
    connect("eval").declare_subscriber(f"{PANDA}/truth/*", evaluation)

    def send():
        sim.put(truth, b"truth")
        sim.put(f"{PANDA}/state/scene", b"scene")

    deliver(send, evaluation, truth)
    deliver(send, recorder, f"{PANDA}/state/scene")  # the recorder gets everything else
    deliver(send, dashboard, f"{PANDA}/state/scene")
    settle(dashboard, f"{PANDA}/state/scene")
    assert truth not in recorder.keys
    assert truth not in dashboard.keys
