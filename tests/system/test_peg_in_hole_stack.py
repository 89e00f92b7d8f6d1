"""Whole-stack runs over real Zenoh on loopback: router, sim, controller, six agents, job."""

import csv
import subprocess
import sys
import threading

from stack_helpers import REPO, start_stack

from a3cqp.v1 import control_pb2, job_pb2, state_pb2
from evaluation.campaign import TrialSpec
from evaluation.evaluate import run_controller
from services.common.bus import Bus
from services.common.config import load_config


def _dominant_task(status) -> int:
    """0 IK, 1 AC, 2 FC: the largest weight of the tool axis (local z)."""
    w = list(status.weights_local[6:9])
    return w.index(max(w))


def test_one_cycle_of_the_stacks_job_visits_ik_fc_and_ac(stack_cfg, router, services):
    """The job and the operator as `a3cqp up` runs them (deploy/compose.yaml), on the simulator's own
    seeded clamping error: IK in free motion, FC on the rim, AC in the operator's hand."""
    events, truth, visited = [], [], {}
    done = threading.Event()
    with Bus("test-probe", stack_cfg, health=False) as bus:
        def on_event(msg, _key):
            events.append(msg)
            if msg.kind == job_pb2.JobEvent.FAILURE or (msg.kind == job_pb2.JobEvent.PHASE
                                                        and msg.phase == "done"):
                done.set()

        def on_status(msg, _key):
            dominant = len(msg.weights_local) == 18 and max(msg.weights_local[6:9]) > 0.9
            if msg.stamp.step % 10 == 0 and dominant:
                visited.setdefault(_dominant_task(msg), set()).add(msg.phase)

        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
        bus.subscribe(bus.keys.controller_status, control_pb2.ControllerStatus, on_status)
        bus.subscribe(bus.keys.truth("peg_in_hole"), state_pb2.Truth, lambda m, _k: truth.append(m))
        start_stack(services, router, ["peg-in-hole", "--cycles", "1"], "peg_in_hole",
                    extra=(("operator", "disengage"),))
        assert done.wait(300), f"the cycle did not end; events: {[(e.kind, e.phase) for e in events]}"
    kinds = [job_pb2.JobEvent.Kind.Name(e.kind) for e in events]
    assert "FAILURE" not in kinds and kinds.count("SUCCESS") == 2, kinds
    phases = [e.phase for e in events if e.kind == job_pb2.JobEvent.PHASE]
    assert phases == ["home", "approach", "insert", "inserted", "disengage", "return", "insert", "inserted",
                      "disengage", "home", "done"], phases
    assert [e.reason for e in events if e.reason == "disengaged"] == ["disengaged"] * 2
    assert visited.get(0, set()) >= {"home", "approach"}, visited   # IK in free motion
    assert "insert" in visited.get(2, set()), visited                # FC on the rim and in the bore
    assert "disengage" in visited.get(1, set()), visited             # AC in the operator's hand
    assert any(t.inserted for t in truth), "the simulator's ground truth never saw the peg inside"
    touch = next(t for t in truth if t.in_contact)
    assert touch.rotation_misalignment_deg > 2.0  # the hole is tilted where the job believes it is not


def test_eval_command_writes_table_and_figures(tmp_path):
    config = tmp_path / "a3cqp.yaml"
    source = (REPO / "services/common/a3cqp.yaml").read_text()
    # Short trials: one insertion each (the operator still pulls the peg out), under the paper's
    # conditions (the hole tilted where the job believes it is not, the approach 12 mm off).
    config.write_text(source + "\njob:\n  peg:\n    insertions: 1\n  eval:\n    trial_sim_s: 20.0\n")
    out = tmp_path / "eval"
    result = subprocess.run([sys.executable, "-m", "services.cli", "--config", str(config), "eval",
                             "peg-in-hole", "--trials", "3", "--seed", "3", "--out", str(out),
                             "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    rows = list(csv.DictReader(open(out / "trials.csv")))
    assert [int(r["trial"]) for r in rows] == [0, 1, 2]
    assert {"seed", "success", "insertion_time_s", "translation_misalignment_mm",
            "rotation_misalignment_deg"} <= set(rows[0])
    assert all(r["success"] == "1" and r["disengagements"] == "1" for r in rows), rows
    assert all(float(r["rotation_misalignment_deg"]) > 2.0 for r in rows), rows
    table = (out / "table6.md").read_text()
    assert "| this project | 3 | 3 | 100.0 % (" in table and "| Conditions | |" in table
    for figure in ("fig6_misalignment.png", "fig7_trial0.png"):
        assert (out / figure).stat().st_size > 10_000


def test_a_peg_that_wedged_in_a_tilted_bore_follows_it_in(tmp_path):
    """A trial of an earlier campaign: the hole tilted 3.68° and 0.97 mm off where the job believes
    it, the peg touching down 11.9 mm off the bore's axis. Held at the believed axis and orientation,
    the peg wedged 9–12 mm deep and timed out; with the job's target yielding to the sensed side
    wrench in the bore (services/job/accommodation.py) it goes in."""
    config = tmp_path / "a3cqp.yaml"
    source = (REPO / "services/common/a3cqp.yaml").read_text()
    config.write_text(source + "\njob:\n  peg:\n    insertions: 1\n  eval:\n    trial_sim_s: 25.0\n")
    cfg = load_config(str(config))
    trial = TrialSpec(index=0, seed=11, offset=(-0.000944, 0.000242, 0.0, -0.064256, 0.001041),
                      tolerance=0.013951, approach_error=(0.002921, -0.012770, 0.0, 0.0),
                      belief=(0.0,) * 5)
    [row] = run_controller(cfg, "adaptive", [trial], tmp_path / "eval", 1, False)
    assert row["rotation_misalignment_deg"] > 3.5, row
    assert row["translation_misalignment_mm"] > 10.25, row  # on the rim, off the bore
    assert row["success"] == 1 and row["disengagements"] == 1, row
    assert row["insertion_time_s"] < 10.0, row  # the insertion timeout is 20 s
