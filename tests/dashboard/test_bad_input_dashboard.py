"""Bad input on every key the dashboard subscribes to, in process: the real Dashboard on a
Viser server on a free port, its bus isolated.  ``controller/status`` is kept raw and decoded by
the render tick; the slow keys are decoded by the bus.  Every sample is used or
rejected (and counted in health), and neither the render tick nor the slow tick ever fails."""

from __future__ import annotations

import pytest
from bad_input import assert_accounted, bad_payloads, counts, decodes, isolated_bus
from hypothesis import given, settings
from hypothesis import strategies as st

from a3cqp.v1 import control_pb2, health_pb2, job_pb2, robot_pb2, state_pb2
from services.common.config import load_config
from services.dashboard.node import Dashboard


@pytest.fixture(scope="module")
def dash():
    import viser

    cfg = load_config()
    bus = isolated_bus(cfg, "dashboard")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    dash = Dashboard(cfg, bus, server)
    dash.scene3d.robot_loaded.join(60)
    yield dash
    dash.close()
    server.stop()
    bus.close()


def status():
    msg = control_pb2.ControllerStatus(weights_local=[1.0, 0.0, 0.0] * 6, f_d=[0.0] * 6, e_x_local=[0.0] * 6,
                                       f_env_local=[0.0] * 6, f_ope_local=[0.0] * 6, f_star=[0.0] * 6,
                                       dominant_task=[1] * 6, phase="insert",
                                       q=[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    msg.stamp.step, msg.stamp.sim_time = 10, 0.01
    msg.pose.position.extend([0.3, 0.0, 0.4])
    msg.pose.quaternion.extend([1.0, 0.0, 0.0, 0.0])
    msg.target.CopyFrom(msg.pose)
    return msg


def scene():
    msg = state_pb2.ScenePoses(scene="peg_in_hole")
    obj = msg.objects.add(name="hole_plate", half_extents=[0.05, 0.05, 0.01])
    obj.pose.position.extend([0.3, 0.0, 0.3])
    obj.pose.quaternion.extend([0.0, 0.0, 0.0, 1.0])
    return msg


def health():
    msg = health_pb2.Health(service="sim", received=10, rejected=1, loop_p50_us=20.0, rate_hz=1000.0)
    msg.counters["received/a3cqp/panda/cmd/torque"] = 10
    return msg


def robot_status():
    return robot_pb2.RobotStatus(state="running", cycles=100, success_rate=0.99, compute_p50_us=100.0,
                                 compute_p99_us=300.0, ft_available=True, robot="127.0.0.1")


def robot_fault():
    return robot_pb2.RobotFault(kind="reflex", detail="cartesian_reflex", errors=["cartesian_reflex_flag"],
                                step=5)


RAW = {"controller_status": (control_pb2.ControllerStatus, status)}
DECODED = {"scene": (state_pb2.ScenePoses, scene), "job_event": (job_pb2.JobEvent, job_pb2.JobEvent),
           "health": (health_pb2.Health, health), "robot_status": (robot_pb2.RobotStatus, robot_status),
           "robot_fault": (robot_pb2.RobotFault, robot_fault)}


@pytest.mark.parametrize("name", list(RAW) + list(DECODED))
@settings(max_examples=50, deadline=None)
@given(data=st.data())
def test_bad_samples_are_counted_and_the_view_survives(dash, name, data):
    cls, valid = {**RAW, **DECODED}[name]
    bus = dash.bus
    key = bus.keys.health("sim") if name == "health" else getattr(bus.keys, name)
    _kind, payload = data.draw(bad_payloads(valid()))
    before = counts(bus, key)
    assert bus.inject(key, payload) == 1
    dash.tick()
    dash.slow_tick()
    if name in RAW:  # decoded by the tick: rejected there, or used
        assert counts(bus, key)[1] == before[1] + (0 if decodes(cls, payload) else 1)
    else:
        assert_accounted(bus, key, cls, payload, before)
    bus.inject(bus.keys.controller_status, status().SerializeToString())
    dash.tick()
    assert dash.last_status is not None
