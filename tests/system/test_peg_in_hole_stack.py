"""Whole-stack runs over real Zenoh on loopback: router, sim, controller, six agents, job."""

import csv
import subprocess
import sys
import threading

from stack_helpers import REPO, start_stack

from a3cqp.v1 import job_pb2, state_pb2
from services.common.bus import Bus


def test_peg_in_hole_trial_succeeds_with_phases_in_order(stack_cfg, router, services):
    events, truth = [], []
    done = threading.Event()
    with Bus("test-probe", stack_cfg, health=False) as bus:
        def on_event(msg, _key):
            events.append(msg)
            if msg.kind in (job_pb2.JobEvent.SUCCESS, job_pb2.JobEvent.FAILURE):
                done.set()

        bus.subscribe(bus.keys.job_event, job_pb2.JobEvent, on_event)
        bus.subscribe(bus.keys.truth("peg_in_hole"), state_pb2.Truth, lambda m, _k: truth.append(m))
        start_stack(services, router, ["peg-in-hole", "--cycles", "1"], "peg_in_hole")
        assert done.wait(180), f"no success/failure event; events: {[e.phase for e in events]}"
    kinds = [job_pb2.JobEvent.Kind.Name(e.kind) for e in events]
    assert "SUCCESS" in kinds, kinds
    phases = [e.phase for e in events if e.kind == job_pb2.JobEvent.PHASE]
    assert phases[:3] == ["home", "approach", "insert"], phases
    assert any(t.inserted for t in truth), "the simulator's ground truth never saw the peg inside"


def test_eval_command_writes_table_and_figures(tmp_path):
    config = tmp_path / "a3cqp.yaml"
    source = (REPO / "services/common/a3cqp.yaml").read_text()
    # Short trials: no approach error, so each trial is a quick straight insertion.
    config.write_text(source + "\njob:\n  eval:\n    max_approach_error: 0.0\n"
                      "    max_approach_tilt_deg: 0.0\n    trial_sim_s: 15.0\n")
    out = tmp_path / "eval"
    result = subprocess.run([sys.executable, "-m", "services.cli", "--config", str(config), "eval",
                             "peg-in-hole", "--trials", "2", "--seed", "3", "--out", str(out),
                             "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    rows = list(csv.DictReader(open(out / "trials.csv")))
    assert [int(r["trial"]) for r in rows] == [0, 1]
    assert {"seed", "success", "insertion_time_s", "translation_misalignment_mm",
            "rotation_misalignment_deg"} <= set(rows[0])
    assert all(r["success"] == "1" for r in rows), rows
    table = (out / "table6.md").read_text()
    assert "| 2 | 2 | 100.0 % |" in table
    for figure in ("fig6_misalignment.png", "fig7_trial0.png"):
        assert (out / figure).stat().st_size > 10_000
