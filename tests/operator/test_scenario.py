import numpy as np
import pytest

from services.operator.scenario import SCENARIO_DIR, Operator, ScenarioError, load, parse


def test_shipped_scenarios_load():
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))
    assert names == ["disengage", "perturb", "relocate", "relocate3"]
    for name in names:
        _, segments = load(name)
        assert segments


@pytest.mark.parametrize("doc, message", [
    ({}, "segments"),
    ({"segments": [{"kind": "shove", "start_s": 0, "duration_s": 1}]}, r"segments\[0\]\.kind"),
    ({"segments": [{"kind": "constant", "start_s": 0, "duration_s": 1}]}, r"segments\[0\]\.wrench: missing"),
    ({"segments": [{"kind": "constant", "start_s": 0, "duration_s": 1, "wrench": [1, 2]}]},
     r"wrench: expected a list of 6"),
    ({"segments": [{"kind": "constant", "start_s": 0, "duration_s": -1, "wrench": [0] * 6}]},
     r"duration_s: must be > 0"),
    ({"segments": [{"kind": "spring", "start_s": "soon", "duration_s": 1, "offset": [0, 0, 0],
                    "stiffness": 1, "max_force": 1}]}, r"start_s: expected a finite number"),
    ({"segments": [{"kind": "constant", "start_s": 0, "duration_s": 1, "wrench": [0] * 6, "x": 1}]},
     r"unknown field\(s\) \['x'\]"),
])
def test_errors_name_the_field(doc, message):
    with pytest.raises(ScenarioError, match=message):
        parse(doc)


def test_bad_yaml_file_is_a_clear_error(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("segments: [\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load(str(path))


def test_spring_follows_a_moving_hand_and_is_capped():
    _, segs = parse({"segments": [{"kind": "spring", "start_s": 1.0, "duration_s": 1.0,
                                   "offset": [0.1, 0, 0], "stiffness": 1000.0, "max_force": 30.0}]})
    op = Operator(segs)
    tool = np.array([0.3, 0.0, 0.4])
    assert np.allclose(op.wrench(0.5, tool), 0)           # not yet
    assert np.allclose(op.wrench(1.0, tool), 0)           # grabbed where the tool is
    mid = op.wrench(1.5, tool)                             # the hand is 5 cm ahead: 50 N, capped
    assert mid[0] == pytest.approx(30.0) and np.allclose(mid[1:], 0)
    assert np.allclose(op.wrench(1.5, tool + [0.05, 0, 0]), 0, atol=1e-9)  # the tool followed
    assert np.allclose(op.wrench(2.5, tool), 0)           # released


def test_spring_hand_moves_over_move_s_then_holds():
    _, segs = parse({"segments": [{"kind": "spring", "start_s": 0.0, "duration_s": 2.0, "move_s": 0.5,
                                   "offset": [0.1, 0, 0], "stiffness": 100.0, "max_force": 30.0}]})
    op = Operator(segs)
    tool = np.array([0.3, 0.0, 0.4])
    op.wrench(0.0, tool)  # grabbed
    assert op.wrench(0.5, tool)[0] == pytest.approx(10.0)  # the hand has arrived, 10 cm ahead
    assert op.wrench(1.9, tool)[0] == pytest.approx(10.0)  # and stays there until the release
    with pytest.raises(ScenarioError, match="move_s"):
        parse({"segments": [{"kind": "spring", "start_s": 0.0, "duration_s": 1.0, "move_s": 2.0,
                             "offset": [0.1, 0, 0], "stiffness": 100.0, "max_force": 30.0}]})


def test_random_pushes_are_seeded_and_bounded():
    doc = {"segments": [{"kind": "random", "start_s": 0, "duration_s": 1, "max_force": 10,
                         "period_s": 0.1, "seed": 4}]}
    a, b = Operator(parse(doc)[1]), Operator(parse(doc)[1])
    times = np.arange(0, 1, 0.05)
    forces = [a.wrench(t, [0, 0, 0]) for t in times]
    assert all(np.allclose(f, b.wrench(t, [0, 0, 0])) for f, t in zip(forces, times, strict=True))
    assert all(np.linalg.norm(f[:3]) <= 10 + 1e-9 for f in forces)
    assert len({tuple(np.round(f, 6)) for f in forces}) >= 5


def _grip(extra=None, **segment):
    seg = {"kind": "spring", "start_s": 0.0, "duration_s": 2.0, "offset": [0.0, 0.0, 0.05],
           "stiffness": 600.0, "max_force": 30.0, **segment}
    return Operator(parse({"segments": [seg, *(extra or [])]})[1])


def test_a_segment_on_a_phase_starts_each_time_the_job_enters_it():
    op = _grip(on_phase="inserted", start_s=0.5, duration_s=1.0)
    tcp = np.zeros(3)
    assert not op.wrench(0.0, tcp, "insert").any() and not op.wrench(3.0, tcp, "inserted").any()
    assert op.wrench(3.6, tcp, "inserted")[2] > 0.0          # 0.6 s after entering "inserted"
    assert op.wrench(3.8, tcp, "disengage")[2] > 0.0         # and on while the job moves on
    assert not op.wrench(4.6, tcp, "disengage").any()        # its second is over
    op.wrench(9.0, tcp, "return")
    op.wrench(10.0, tcp, "inserted")                        # entered again: armed again
    assert op.wrench(10.6, tcp, "inserted")[2] > 0.0
    op.reset()                                              # a new episode: nothing seen yet
    assert not op.wrench(10.6, tcp, "").any()
    waiting = {"kind": "constant", "start_s": 1.0, "duration_s": 1.0, "wrench": [1, 0, 0, 0, 0, 0],
               "on_phase": "inserted"}
    assert Operator(parse({"segments": [waiting]})[1]).end_s == 0.0  # no timed segment


def test_the_hand_damps_the_tool_and_holds_its_orientation():
    plain = _grip()
    damped = _grip(damping=40.0, angular_stiffness=20.0, angular_damping=2.0)
    upright = np.array([1.0, 0.0, 0.0, 0.0])                # the tool's grabbed orientation (xyzw)
    for op in (plain, damped):
        op.wrench(1.0, np.zeros(3), "", upright)
    # 0.01 s later the tool flies up at 1 m/s: the damper brakes it, the bare spring does not
    fast = np.array([0.0, 0.0, 0.01])
    assert damped.wrench(1.01, fast, "", upright)[2] < plain.wrench(1.01, fast, "", upright)[2] - 30.0
    tilted = np.array([np.cos(0.05), np.sin(0.05), 0.0, 0.0])  # turned 0.1 rad about z
    torque = _grip(angular_stiffness=20.0)
    torque.wrench(1.0, np.zeros(3), "", upright)
    turned = torque.wrench(1.02, np.zeros(3), "", tilted)[3:]
    assert turned[2] == pytest.approx(-2.0, abs=0.05) and abs(turned[0]) < 1e-9  # turned back about z
    with pytest.raises(ScenarioError, match="damping"):
        parse({"segments": [{"kind": "spring", "start_s": 0, "duration_s": 1, "offset": [0, 0, 0],
                             "stiffness": 1, "max_force": 1, "damping": -1}]})
    with pytest.raises(ScenarioError, match="on_phase"):
        parse({"segments": [{"kind": "constant", "start_s": 0, "duration_s": 1, "wrench": [0] * 6,
                             "on_phase": 3}]})
