"""The dashboard on a real arm, in process (the real Dashboard on a Viser server on a free port, its
bus isolated; samples injected through the bus's own validation): ``robot/status`` shows the robot
panel (hidden on the simulator), ``robot/fault`` a fault notice with a Recover button that publishes
``robot/control`` {recover}; a ``cleared`` fault takes the notice away."""

from __future__ import annotations

import pytest
from bad_input import Capture, isolated_bus

from a3cqp.v1 import robot_pb2
from services.common.config import load_config
from services.dashboard.node import Dashboard


@pytest.fixture(scope="module")
def shared_dash():
    import viser

    cfg = load_config()
    bus = isolated_bus(cfg, "dashboard")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = Dashboard(cfg, bus, server)
    yield dash
    dash.scene3d.robot_loaded.join(60)  # its meshes stream in on a thread: done before the server stops
    dash.close()
    server.stop()
    bus.close()


@pytest.fixture
def dash(shared_dash):
    """The module's dashboard as on the simulator: no robot seen, no fault, nothing sent."""
    d = shared_dash
    with d.state.lock:
        d.state.robot_status, d.state.robot_fault = None, None
        d.state.robot_seq += 1
        d.state.services.pop("controller", None)
    d.login.token = None
    d.pub_robot = Capture()
    d.tick()
    return d


def inject(dash, key: str, msg) -> None:
    assert dash.bus.inject(getattr(dash.bus.keys, key), msg.SerializeToString()) == 1
    dash.tick()


def status(state="running", ft=True):
    return robot_pb2.RobotStatus(state=state, cycles=5000, success_rate=0.999, compute_p50_us=150.0,
                                 compute_p99_us=380.0, ft_available=ft, robot="127.0.0.1")


def test_on_the_simulator_the_robot_panel_and_the_notice_stay_hidden(dash):
    dash.tick()
    dash.slow_tick()
    assert not dash.panels.robot_panel.visible and not dash.panels.fault_box.visible


def test_robot_status_shows_the_panel(dash):
    inject(dash, "robot_status", status(ft=False))
    panel = dash.panels.robot_panel
    assert panel.visible and "running" in panel.content and "cycles 5000" in panel.content
    assert "no F/T: force control off" in panel.content and "p99 380 µs" in panel.content
    assert not dash.panels.fault_box.visible


def test_a_fault_shows_the_notice_whose_recover_publishes_robot_control_until_it_clears(dash):
    inject(dash, "robot_status", status())
    inject(dash, "robot_fault", robot_pb2.RobotFault(kind="communication", detail="communication_constraints",
                                                     errors=["communication_constraints_violation"], step=77))
    p = dash.panels
    assert p.fault_box.visible
    assert "ROBOT FAULT: communication" in p.fault_text.content
    assert "`communication_constraints_violation`" in p.fault_text.content
    assert not p.btn_recover.disabled

    dash.recover()  # the controller is not alive: refused, nothing sent
    assert dash.pub_robot.items == [] and "not running" in p.recover_note.content
    dash.state.on_alive("controller", True)
    dash.recover()
    assert [m.command for m in dash.pub_robot.items] == ["recover"]
    assert isinstance(dash.pub_robot.last, robot_pb2.RobotControl)
    assert "recover sent" in p.recover_note.content

    inject(dash, "robot_status", status(state="recovering"))
    assert p.fault_box.visible and "recovering" in p.robot_panel.content
    inject(dash, "robot_fault", robot_pb2.RobotFault(cleared=True, detail="recovered", step=80))
    inject(dash, "robot_status", status())
    assert not p.fault_box.visible and p.recover_note.content == ""
    assert p.robot_panel.visible and "running" in p.robot_panel.content


def test_the_recover_button_goes_through_the_login_guard(dash):
    """The button's callback is recover behind the login: a client not logged in sends nothing."""
    dash.state.on_alive("controller", True)
    inject(dash, "robot_fault", robot_pb2.RobotFault(kind="reflex", detail="x"))
    (callback,) = dash.panels.btn_recover._impl.update_cb
    click = type("Event", (), {"client_id": 7, "client": None, "target": dash.panels.btn_recover})()
    dash.login.token = "secret"  # a dashboard served beyond loopback
    callback(click)
    assert dash.pub_robot.items == [] and "controls locked" in dash.panels.feedback.content
    dash.login.attempt(7, "secret")
    callback(click)
    assert [m.command for m in dash.pub_robot.items] == ["recover"]


def test_on_the_simulator_the_sims_controls_show_and_grey_out_when_it_is_down(dash):
    p = dash.panels
    assert p.scene_box.visible and p.push_box.visible
    dash.slow_tick()  # no sim alive here
    assert p.btn_push.disabled and p.btn_reset_sim.disabled
    assert "`sim` is not running" in p.control_note.content


# -- the FR3: a3cqp dashboard --robot franka ------------------------------------------------------------

@pytest.fixture(scope="module")
def fr3_dash():
    import viser

    from services.dashboard import fr3_view

    cfg = load_config()
    bus = isolated_bus(cfg, "dashboard")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fr3_view, "franky_sim_assets", lambda: None)  # primitives, franky-sim installed or not
        dash = Dashboard(cfg, bus, server, robot="franka")
        dash.scene3d.robot_loaded.join(60)
    assert dash.scene3d.urdf is not None, dash.scene3d.robot_error
    dash.pub_wrench, dash.pub_sim = Capture(), Capture()
    yield dash
    dash.close()
    server.stop()
    bus.close()


def test_on_the_fr3_the_sims_controls_are_hidden_and_the_robot_panel_shown(fr3_dash):
    p = fr3_dash.panels
    assert not p.scene_box.visible and not p.push_box.visible
    fr3_dash.tick()
    fr3_dash.slow_tick()
    assert p.robot_panel.visible and "waiting for `robot/status`" in p.robot_panel.content
    assert "sim" not in p.control_note.content  # hidden, not greyed out with a note
    assert "| sim |" not in p.health.content
    inject(fr3_dash, "robot_status", status())
    assert p.robot_panel.visible and "running" in p.robot_panel.content


def test_on_the_fr3_the_sims_commands_send_nothing(fr3_dash):
    fr3_dash.state.on_alive("sim", True)  # even with a process of that name on the bus
    try:
        assert not fr3_dash.push((5.0, 0.0, 0.0), 0.5)
        fr3_dash.reset_sim("peg_in_hole", 0)
    finally:
        fr3_dash.state.on_alive("sim", False)
    assert fr3_dash.pub_wrench.items == [] and fr3_dash.pub_sim.items == []
    assert "no simulator" in fr3_dash.panels.feedback.content


def test_the_fr3_moves_with_the_joints_the_controller_publishes(fr3_dash):
    """controller/status carries the joints of state/joints (the FR3's 7 angles): the FR3 is drawn
    at them."""
    import numpy as np

    from a3cqp.v1 import control_pb2

    scene3d = fr3_dash.scene3d
    assert "link4" in scene3d.urdf_model.link_map and scene3d.robot_visuals == "primitives"
    for k, q in enumerate(([0.1, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8], [0.5, -0.2, 0.3, -1.8, -0.4, 1.9, 0.1])):
        msg = control_pb2.ControllerStatus(weights_local=[1.0, 0.0, 0.0] * 6, f_d=[0.0] * 6,
                                           e_x_local=[0.0] * 6, f_env_local=[0.0] * 6,
                                           f_ope_local=[0.0] * 6, f_star=[0.0] * 6,
                                           dominant_task=[1] * 6, q=q)
        msg.stamp.step, msg.stamp.sim_time = 100 + k, 0.1 + k
        inject(fr3_dash, "controller_status", msg)
        assert np.allclose(scene3d.urdf_model.cfg, q)
