"""Hand guidance on the whole stack over Zenoh: the shipped policy's agents choose the weights, the
operator service pushes link 7, and the tool follows at eq. 17's F / C_d (no job: the controller holds
the first pose between pushes)."""

import threading

import numpy as np
import pinocchio as pin
import yaml
from stack_helpers import start_stack

from a3cqp.v1 import agent_pb2, control_pb2
from services.common.bus import Bus
from services.common.keys import AXES
from services.operator.push_response import Push, push_figures, scenario_segments

# Scenario times are counted from the operator's first sample (sim time ~0); 3 s between pushes let the
# agents hand the axis back to IK and the tool return to the held pose.
PUSHES = [Push(axis=1, force=6.0, start_s=1.0, duration_s=1.5),
          Push(axis=0, force=-15.0, start_s=5.5, duration_s=1.0),
          Push(axis=2, force=15.0, start_s=9.5, duration_s=1.0)]
END_S = 11.0


def test_the_tool_follows_the_hand_at_f_over_cd(stack_cfg, router, services, tmp_path):
    scenario = tmp_path / "pushes.yaml"
    scenario.write_text(yaml.safe_dump(scenario_segments(PUSHES)))
    times, positions, quats, pushes = [], [], [], []
    w2 = {axis: [] for axis in AXES[:3]}
    done = threading.Event()
    with Bus("test-probe", stack_cfg, health=False) as bus:
        def on_status(msg, _key):
            if msg.stamp.step % 10 or len(msg.pose.position) != 3:
                return
            times.append(msg.stamp.sim_time)

            positions.append(list(msg.pose.position))
            quats.append(list(msg.pose.quaternion))
            if msg.stamp.sim_time >= END_S:
                done.set()

        def on_agent(msg, _key):
            if msg.axis in w2:
                w2[msg.axis].append((msg.stamp.sim_time, msg.w2))


        def on_push(msg, _key):
            if any(msg.wrench):
                pushes.append((msg.stamp.sim_time, list(msg.wrench)))

        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, on_status)
        for axis in AXES[:3]:
            bus.subscribe(bus.keys.agent_out(axis), agent_pb2.AgentOutput, on_agent)
        bus.subscribe(bus.keys.operator_wrench, control_pb2.OperatorWrench, on_push)
        start_stack(services, router, None, "empty", extra=(["operator", str(scenario)],))
        assert done.wait(240), f"the stack stopped at sim time {times[-1] if times else None}"
    t = np.array(times)
    c = stack_cfg.controller
    bound = c.tcp_speed_share * stack_cfg.robot.tcp_speed_max
    report = []
    for planned in PUSHES:
        onset = min(ts for ts, w in pushes if w[planned.axis] * planned.force > 0)
        push = Push(planned.axis, planned.force, onset, planned.duration_s)
        i = int(np.searchsorted(t, onset))
        x, y, z, qw = quats[i][0], quats[i][1], quats[i][2], quats[i][3]
        R = pin.Quaternion(qw, x, y, z).toRotationMatrix()
        # eq. 17 itself needs a few Lambda_d / C_d to reach F / C_d from the speed the switch found
        fig = push_figures(push, t, positions, R, w2, c.cd_lin, bound, settle_s=3 * c.lambda_d_lin / c.cd_lin)
        report.append(fig)
    for fig in report:  # every push first, so that a failure shows all of them
        print(fig.as_dict())
    for fig in report:
        assert fig.switch_s <= 1.0, fig  # the agents hand the pushed axis to AC within 1 s
        assert fig.speed_ratio_max <= 1.25, fig  # never faster than eq. 17 (or the tool-speed bound)
    six = report[0]  # 6 N for 1.5 s: settled at F / C_d, and >= 40 % of F T / C_d travelled
    assert 0.75 <= six.speed_ratio_min, six
    assert six.displacement_ratio >= 0.4, six
    for fig in report[1:]:  # 15 N for 1 s: the switch takes 0.7 s, the push ends 0.3 s later
        assert fig.end_speed_ratio >= 0.6, fig
