"""Hand guidance on the whole stack over Zenoh: the shipped policy's agents choose the weights, the
operator service pushes link 7, and the tool follows at eq. 17's F / C_d (no job: the controller holds
the first pose between pushes)."""

import yaml
from stack_helpers import start_stack

from services.common.bus import Bus
from services.operator.push_response import Push, PushRecorder, scenario_segments

# Scenario times are counted from the operator's first sample (sim time ~0); 3 s between pushes let the
# agents hand the axis back to IK and the tool return to the held pose.
PUSHES = [Push(axis=1, force=6.0, start_s=1.0, duration_s=1.5),
          Push(axis=0, force=-15.0, start_s=5.5, duration_s=1.0),
          Push(axis=2, force=15.0, start_s=9.5, duration_s=1.0)]
END_S = 11.0


def test_the_tool_follows_the_hand_at_f_over_cd(stack_cfg, router, services, tmp_path):
    scenario = tmp_path / "pushes.yaml"
    scenario.write_text(yaml.safe_dump(scenario_segments(PUSHES)))
    with Bus("test-probe", stack_cfg, health=False) as bus:
        rec = PushRecorder(bus, END_S)
        start_stack(services, router, None, "empty", extra=(["operator", str(scenario)],))
        assert rec.done.wait(240), f"the stack stopped at sim time {rec.times[-1] if rec.times else None}"
    report = rec.figures(stack_cfg, PUSHES)
    for fig in report:  # every push first, so that a failure shows all of them
        print(fig.as_dict())
    for fig in report:
        assert fig.switch_s <= 1.0, fig  # the agents hand the pushed axis to AC within 1 s
        assert fig.speed_ratio_max <= 1.25, fig  # never faster than eq. 17 (or the tool-speed bound)
        assert 0.75 <= fig.speed_ratio_min, fig  # within 25 % of F / C_d from the switch to the end
    assert report[0].displacement_ratio >= 0.4, report[0]  # 6 N for 1.5 s: >= 40 % of F T / C_d
