"""A polishing job (re)started with the tool already on the plate (the job process was
killed mid-polish and restarted): it polishes on right there instead of first approaching 3 cm
above, which the agents, seeing the contact, would never let the tool do."""

import numpy as np

from services.common.config import load_config
from services.job.node import make_job, nominal_fixture


def run(job, tcp, steps=1500, dt=0.01):
    phases = []
    plate_top = job.plate[2]
    for k in range(steps):
        pressing = 20.0 if tcp[2] <= plate_top else 0.0  # the sensed contact force of a pressing tool
        state = job.update(k * dt, tcp, 0.0, pressing)
        if not phases or phases[-1] != state.phase:
            phases.append(state.phase)
        tcp = tcp + 0.8 * (np.asarray(state.target) - tcp)
    return phases, job


def test_restarted_on_the_plate_polishes_on_where_the_tool_is():
    cfg = load_config(overrides={"job": {"cycles": 1, "polish": {"circles": 1, "circle_period_s": 1.0}}})
    fixture = nominal_fixture("polishing", cfg)
    on_plate = np.array([fixture[0][0] + 0.05, fixture[0][1] - 0.02, fixture[0][2] - 0.002])
    phases, job = run(make_job("polishing", cfg, on_plate, fixture), on_plate)
    assert phases[:2] == ["contact", "polish"], phases
    assert np.allclose(job.zone, on_plate[:2])


def test_started_above_the_plate_approaches_first():
    cfg = load_config(overrides={"job": {"cycles": 1}})
    fixture = nominal_fixture("polishing", cfg)
    above = fixture[0] + [0.0, 0.0, 0.15]
    phases, _job = run(make_job("polishing", cfg, above, fixture), above, steps=300)
    assert phases[0] == "approach"
