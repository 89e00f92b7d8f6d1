"""The dashboard's pure parts: plot history, per-axis series, force arrows, URDF paths, RTF, the robot
panel and the fault notice."""

from __future__ import annotations

import numpy as np
import pytest

from a3cqp.v1 import control_pb2, robot_pb2
from services.dashboard.scene3d import force_arrows, quat_to_rot, strip_package, xyzw_to_wxyz
from services.dashboard.state import (
    AXIS_CHOICES,
    History,
    LiveState,
    axis_series,
    fault_notice,
    robot_summary,
)


def status(t: float, w_z=(0.2, 0.3, 0.5), dom_z=3) -> control_pb2.ControllerStatus:
    w = [1.0, 0.0, 0.0] * 6
    w[6:9] = w_z
    msg = control_pb2.ControllerStatus(weights_local=w, f_d=[0, 0, 7.0, 0, 0, 0],
                                       e_x_local=[0, 0, 0.01, 0, 0, 0],
                                       f_env_local=[0, 0, -4.0, 0, 0, 0], f_ope_local=[0, 0, 1.0, 0, 0, 0],
                                       dominant_task=[1, 1, dom_z, 1, 1, 1])
    msg.stamp.sim_time = t
    return msg


def test_axis_choices_put_z_first():
    assert AXIS_CHOICES[0] == "z" and sorted(AXIS_CHOICES) == sorted(("x", "y", "z", "rx", "ry", "rz"))


def test_history_keeps_a_rolling_window_in_order():
    h = History(50)
    for k in range(120):
        assert h.append_status(status(k * 0.1))
    assert not h.append_status(status(11.9))          # same sim time: not stored twice
    rows = h.window(2.0)
    t = rows[:, 0]
    assert np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(11.9) and t[0] >= 11.9 - 2.0 - 1e-9
    assert len(h.window(1e3)) == 50                   # capacity bounds the history


def test_history_starts_over_when_sim_time_goes_back_and_skips_short_messages():
    h = History(10)
    h.append_status(status(5.0))
    h.append_status(status(1.0))
    assert h.window(100)[:, 0].tolist() == [1.0]
    bad = status(2.0)
    del bad.f_d[:]
    assert not h.append_status(bad)


def test_axis_series_stacks_the_weights_and_flags_the_dominant_task():
    h = History(10)
    h.append_status(status(0.0))
    h.append_status(status(0.1, w_z=(0.6, 0.3, 0.1), dom_z=1))
    s = axis_series(h.window(10), "z")
    assert s["ik"].tolist() == pytest.approx([0.2, 0.6])
    assert s["ik_ac"].tolist() == pytest.approx([0.5, 0.9])
    assert s["all"].tolist() == pytest.approx([1.0, 1.0])
    assert s["dom_fc"].tolist() == [1.0, 0.0] and s["dom_ik"].tolist() == [0.0, 1.0]
    assert s["f_d"].tolist() == [7.0, 7.0] and s["f_env"].tolist() == [-4.0, -4.0]
    assert axis_series(h.window(10), "x")["ik"].tolist() == [1.0, 1.0]


def test_force_arrows_rotate_local_forces_to_the_world():
    # tcp frame turned 180 deg about x (tool pointing down): local +z is world -z
    quat = (1.0, 0.0, 0.0, 0.0)
    assert quat_to_rot(quat) @ np.array([0, 0, 1.0]) == pytest.approx([0, 0, -1.0])
    arrows = force_arrows((0.3, 0.0, 0.4), quat, [0, 0, 10.0, 0, 0, 0], [0] * 6, [5.0, 0, 0, 0, 0, 0], 0.01)
    assert arrows.shape == (3, 2, 3)
    assert arrows[0, 1] - arrows[0, 0] == pytest.approx([0, 0, -0.1])     # f_env
    assert np.linalg.norm(arrows[1, 1] - arrows[1, 0]) == pytest.approx(1e-3)  # zero: a stub
    assert arrows[2, 1] - arrows[2, 0] == pytest.approx([0.05, 0, 0])     # f* (already in W)
    assert xyzw_to_wxyz((0.1, 0.2, 0.3, 0.9)).tolist() == [0.9, 0.1, 0.2, 0.3]


def test_filename_handler_strips_package_urls(tmp_path):
    assert strip_package("package://meshes/a.obj", tmp_path) == str(tmp_path / "meshes/a.obj")
    assert strip_package("/abs/b.obj", tmp_path) == "/abs/b.obj"


def test_live_state_tracks_liveliness_and_the_realtime_factor():
    st = LiveState()
    st.on_alive("sim", True)
    st.on_alive("sim", False)
    assert not st.is_alive("sim") and st.services["sim"].seen_alive and st.services["sim"].changes == 2
    for k in range(11):
        st.note_sim_time(k * 0.3, wall=100.0 + k * 0.1)   # 3x real time
    assert st.realtime_factor() == pytest.approx(3.0)
    st.note_sim_time(0.0, wall=101.2)                        # sim restarted: start over
    assert st.realtime_factor() is None


@pytest.mark.system  # ChildCommand runs `a3cqp no-such-command` as a process
def test_a_child_command_that_fails_says_why():
    from services.dashboard.subproc import ChildCommand

    child = ChildCommand("recorder")
    assert child.describe() == "recorder: idle"
    assert "started" in child.start(["no-such-command"])
    child.proc.wait(60)
    child._reader.join(10)
    text = child.describe()
    assert "FAILED (exit 2)" in text and "invalid choice" in text, text
    assert child.stop() == "recorder is not running"


def robot_status(**kw) -> robot_pb2.RobotStatus:
    fields = dict(state="running", cycles=123456, success_rate=0.998, success_rate_min=0.971,
                  compute_p50_us=182.0, compute_p99_us=421.0, faults=1, recoveries=1, ft_available=True,
                  robot="172.16.0.2")
    return robot_pb2.RobotStatus(**{**fields, **kw})


def test_the_robot_panel_says_the_loop_state_and_its_figures_and_is_hidden_on_the_simulator():
    assert robot_summary(None) is None  # the simulator: no robot/status, no panel
    text = robot_summary(robot_status(), age_s=0.1)
    for part in ("`172.16.0.2`", "running", "cycles 123456", "libfranka success 99.8 % (min 97.1 %)",
                 "p50 182 µs", "p99 421 µs", "F/T ✓", "faults 1", "recoveries 1"):
        assert part in text, (part, text)
    assert "no robot/status" not in text
    assert "no F/T: force control off" in robot_summary(robot_status(ft_available=False))
    assert "**FAULT**" in robot_summary(robot_status(state="fault"))
    assert "recovering" in robot_summary(robot_status(state="recovering"))
    assert "no robot/status for 12 s" in robot_summary(robot_status(), age_s=12.0)


def test_a_fault_shows_a_notice_until_a_cleared_one_arrives():
    st = LiveState()
    assert st.robot() == (None, None, None) and fault_notice(None) is None
    st.on_robot_status(robot_status(), "k")
    status, age, fault = st.robot()
    assert status.cycles == 123456 and 0.0 <= age < 5.0 and fault is None
    assert fault_notice(fault, status) is None
    seq = st.robot_seq
    st.on_robot_fault(robot_pb2.RobotFault(kind="reflex", detail="cartesian_reflex: contact",
                                           errors=["cartesian_reflex_flag", "force_controller_desired_force_"
                                                   "tolerance_violation"], step=4242), "k")
    assert st.robot_seq > seq
    notice = fault_notice(st.robot()[2], status)
    for part in ("ROBOT FAULT: reflex", "cartesian_reflex: contact", "`cartesian_reflex_flag`",
                 "cycle 4242", "Recover"):
        assert part in notice, (part, notice)
    st.on_robot_fault(robot_pb2.RobotFault(cleared=True, detail="recovered"), "k")
    assert st.robot()[2] is None and fault_notice(None, status) is None
    # a dashboard started after the fault: the status says so
    assert "ROBOT FAULT" in fault_notice(None, robot_status(state="fault"))


# -- the FR3's view (services/dashboard/fr3_view.py) ---------------------------------------------------

def _fr3_robot_cfg():
    from services.common.config import load_config
    from services.common.robots.fr3_description import franka_config

    return franka_config(load_config()).robot


def _rpy_matrix(rpy) -> np.ndarray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_the_fr3_primitives_run_along_each_segment_to_the_child_joint():
    """Each link's light cylinder spans its origin -> its child joint (both ends checked through the
    visual's URDF origin); each joint's dark one sits on its axis; link1 and link5, whose child
    joint is at their origin, have the joint's only."""
    import xml.etree.ElementTree as ET

    from services.dashboard import fr3_view

    text, kind = fr3_view.display_urdf_text(_fr3_robot_cfg(), assets=None)
    assert kind == "primitives"
    robot = ET.fromstring(text)
    joints = {j.find("parent").get("link"): j for j in robot.iter("joint")
              if j.find("child").get("link") in (*fr3_view.FR3_LINKS, "link8")}
    for link in robot.iter("link"):
        name = link.get("name")
        if name not in fr3_view.FR3_LINKS:
            continue
        visuals = {v.get("name"): v for v in link.findall("visual")}
        child = np.array([float(c) for c in joints[name].find("origin").get("xyz").split()])
        if name in ("link1", "link5"):
            assert list(visuals) == [f"{name}_joint"] and np.allclose(child, 0.0)
        if name == "link0":
            assert list(visuals) == ["link0_segment"]
        if f"{name}_joint" in visuals:
            origin = visuals[f"{name}_joint"].find("origin")
            assert origin.get("xyz") == "0 0 0" and origin.get("rpy") == "0 0 0"
        segment = visuals.get(f"{name}_segment")
        if segment is not None:
            origin, cylinder = segment.find("origin"), segment.find("geometry/cylinder")
            centre = np.array([float(c) for c in origin.get("xyz").split()])
            axis = _rpy_matrix([float(c) for c in origin.get("rpy").split()]) @ [0.0, 0.0, 1.0]
            half = float(cylinder.get("length")) / 2
            assert np.allclose(centre - half * axis, 0.0, atol=1e-8), name
            assert np.allclose(centre + half * axis, child, atol=1e-8), name
    assert sum(1 for v in robot.iter("visual") if v.get("name", "").endswith("_segment")) == 6


def test_without_franky_sim_the_log_says_once_where_the_meshes_come_from(monkeypatch, caplog):
    from services.dashboard import fr3_view

    monkeypatch.setattr(fr3_view, "_said_no_meshes", False)
    with caplog.at_level("INFO", logger="a3cqp.dashboard"):
        for _ in range(2):
            fr3_view.display_urdf_text(_fr3_robot_cfg(), assets=None)
    said = [r.getMessage() for r in caplog.records if "franky-sim" in r.getMessage()]
    assert len(said) == 1 and "primitives" in said[0] and "installed" in said[0]


def test_franky_sim_is_found_by_its_spec_not_imported(tmp_path, monkeypatch):
    from services.dashboard import fr3_view

    monkeypatch.setattr(fr3_view.importlib.util, "find_spec", lambda _name: None)
    assert fr3_view.franky_sim_assets() is None
    monkeypatch.undo()
    package = tmp_path / "franky_sim"
    (package / "assets").mkdir(parents=True)
    (package / "__init__.py").write_text("raise ImportError('franky_sim was imported')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert fr3_view.franky_sim_assets() is None  # the package without its fr3.urdf
    (package / "assets" / "fr3.urdf").write_text("<robot name='fr3'/>\n")
    assert fr3_view.franky_sim_assets() == package / "assets"
    import sys

    assert "franky_sim" not in sys.modules


def test_franky_sims_visuals_are_taken_per_link_name_with_absolute_mesh_paths(tmp_path, caplog):
    """``fr3_linkN`` (franky-sim) is our ``linkN``; relative and ``package://`` mesh paths are made
    absolute; a named material is filled in from the robot's; a link it lacks, and a URDF with none
    of our links, get primitives (the latter said in the log)."""
    import xml.etree.ElementTree as ET

    from services.dashboard import fr3_view

    (tmp_path / "meshes").mkdir()
    (tmp_path / "fr3.urdf").write_text(
        '<robot name="fr3"><material name="white"><color rgba="1 1 1 1"/></material>'
        '<link name="fr3_link0"><visual><geometry><mesh filename="meshes/link0_vis.dae"/></geometry>'
        '<material name="white"/></visual><collision><geometry><mesh filename="meshes/c.stl"/>'
        '</geometry></collision></link>'
        '<link name="fr3_link4"><visual><origin xyz="0 0 0.1" rpy="0 0 0"/><geometry>'
        '<mesh filename="package://franka_description/meshes/link4_vis.dae"/></geometry></visual></link>'
        '<link name="fr3_hand"><visual><geometry><box size="1 1 1"/></geometry></visual></link></robot>')
    (tmp_path / "meshes" / "link4_vis.dae").write_text("")
    visuals = fr3_view.franky_visuals(tmp_path)
    assert sorted(visuals) == ["link0", "link4"]
    (v0,), (v4,) = visuals["link0"], visuals["link4"]
    assert v0.find("geometry/mesh").get("filename") == str(tmp_path.resolve() / "meshes" / "link0_vis.dae")
    assert v0.find("material/color").get("rgba") == "1 1 1 1"
    assert v4.find("geometry/mesh").get("filename") == str(tmp_path.resolve() / "meshes" / "link4_vis.dae")
    assert v4.find("origin").get("xyz") == "0 0 0.1"

    text, kind = fr3_view.display_urdf_text(_fr3_robot_cfg(), assets=tmp_path)
    robot = ET.fromstring(text)
    link = {lk.get("name"): lk for lk in robot.iter("link")}
    assert kind == "franky-sim meshes"
    assert link["link0"].find("visual/geometry/mesh") is not None and link["link0"].find("collision") is None
    assert link["link2"].find("visual/geometry/cylinder") is not None  # franky-sim has none: primitives

    (tmp_path / "fr3.urdf").write_text('<robot name="other"><link name="base_link"/></robot>')
    with caplog.at_level("WARNING", logger="a3cqp.dashboard"):
        assert fr3_view.display_urdf_text(_fr3_robot_cfg(), assets=tmp_path)[1] == "primitives"
    assert "none of the links" in caplog.text


def test_the_dashboard_takes_robot_sim_or_franka():
    import argparse

    from services.dashboard.node import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args([]).robot is None  # robot.kind
    assert parser.parse_args(["--robot", "franka"]).robot == "franka"
    with pytest.raises(SystemExit):
        parser.parse_args(["--robot", "panda"])
