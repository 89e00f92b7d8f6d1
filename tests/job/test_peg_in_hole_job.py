"""The job state machines on scripted robot motions (no bus, no simulator)."""

import numpy as np
import pytest

from services.common.config import load_config
from services.job.node import make_job, nominal_fixture
from services.job.trajectory import Polyline, Segment, linear, min_jerk, quat_multiply, quat_rotate

HOME = np.array([0.307, 0.0, 0.457])


def follow(job, steps, dt=0.01, lag=0.0, stop_at=None, **extra):
    """Drive the job with a robot that tracks x_d with a first-order lag; returns phases/events."""
    tcp, phases, events = HOME.copy(), [], []
    for k in range(steps):
        state = job.update(k * dt, tcp, **extra)
        events += state.events
        if not phases or phases[-1] != state.phase:
            phases.append(state.phase)
        target = np.array(state.target, dtype=float)
        if stop_at is not None:
            target[2] = max(target[2], stop_at)
        tcp = tcp + (1.0 - lag) * (target - tcp)
        if job.finished:
            break
    return phases, events


def test_peg_phases_in_order_and_success():
    cfg = load_config(overrides={"job": {"cycles": 1}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    phases, events = follow(job, 3000, lag=0.8)
    assert phases == ["home", "approach", "insert", "retract", "done"]
    kinds = [e.kind for e in events]
    assert kinds.count("success") == 1 and "failure" not in kinds
    success = next(e for e in events if e.kind == "success")
    assert 0.5 < success.duration_s < 10


def test_peg_blocked_on_the_rim_times_out():
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insert_timeout_s": 2.0}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    mouth_z = cfg.sim.peg.mouth_height
    _, events = follow(job, 3000, lag=0.8, stop_at=mouth_z)  # never gets below the mouth
    failure = next(e for e in events if e.kind == "failure")
    assert failure.reason == "insertion timeout" and failure.phase == "insert"


def test_lenient_tolerance_switches_before_the_approach_pose():
    cfg = load_config(overrides={"job": {"cycles": 1}})
    strict = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg), tolerance=0.001)
    lenient = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg), tolerance=0.02)

    def switch_time(job):
        tcp = HOME.copy()
        for k in range(2000):
            state = job.update(k * 0.01, tcp)
            if state.phase == "insert":
                return k
            tcp = tcp + 0.2 * (state.target - tcp)
        return None

    assert switch_time(lenient) < switch_time(strict)


def test_tilted_fixture_inserts_along_its_axis():
    cfg = load_config(overrides={"job": {"cycles": 1}})
    angle = np.radians(4.0)
    quat = np.array([np.sin(angle / 2), 0.0, 0.0, np.cos(angle / 2)])
    mouth = np.array([0.31, 0.005, 0.34])
    job = make_job("peg-in-hole", cfg, HOME, (mouth, quat))
    axis = quat_rotate(quat, (0, 0, 1))
    assert np.allclose(job.approach, mouth + cfg.job.peg.approach_height * axis)
    assert np.allclose(job.bottom, mouth - cfg.job.peg.insert_target_depth * axis)
    phases, events = follow(job, 4000, lag=0.8)
    assert "success" in [e.kind for e in events]


def test_polishing_operator_relocation():
    cfg = load_config(overrides={"job": {"cycles": 1, "polish": {"circles": 1, "circle_period_s": 1.0}}})
    job = make_job("polishing", cfg, HOME, nominal_fixture("polishing", cfg))
    tcp, phases, dt = HOME.copy(), [], 0.01
    push = False
    for k in range(4000):
        t = k * dt
        pressing = 20.0 if tcp[2] <= job.plate[2] else 0.0  # the sensed contact force
        state = job.update(t, tcp, f_ope_norm=20.0 if push else 0.0, f_env_normal=pressing)
        if not phases or phases[-1] != state.phase:
            phases.append(state.phase)
        if state.phase == "polish" and job.relocations == 0 and t - job.phase_t0 > 0.3:
            push = True
        if state.phase == "guided":
            tcp = tcp + [0.001, 0.0, 0.0]  # the operator drags the tool along x
            if tcp[0] > job.plate[0] + 0.05:
                push = False
        else:
            tcp = tcp + 0.8 * (state.target - tcp)
        if job.phase == "done":
            break
    assert phases[:5] == ["approach", "contact", "polish", "guided", "hold"]
    assert phases[-2:] == ["polish", "done"]
    assert job.relocations == 1
    assert job.zone[0] > job.plate[0] + 0.04  # polishing resumed where the operator left the tool


def test_polyline_runs_its_segments_one_after_the_other():
    path = Polyline([[0, 0, 0], [0.1, 0, 0], [0.1, 0, -0.1]], speed=0.1, t0=0.0, profile=linear)
    assert np.allclose(path.at(0.5), [0.05, 0, 0]) and np.allclose(path.at(1.5), [0.1, 0, -0.05])
    assert not path.done(1.9) and path.done(2.0) and np.allclose(path.at(5.0), [0.1, 0, -0.1])


def test_trajectory_helpers():
    assert min_jerk(0) == 0 and min_jerk(1) == 1 and min_jerk(0.5) == pytest.approx(0.5)
    seg = Segment([0, 0, 0], [0.1, 0, 0], speed=0.1, t0=1.0)
    assert seg.duration == pytest.approx(1.0)
    assert np.allclose(seg.at(1.0), 0) and np.allclose(seg.at(2.5), [0.1, 0, 0]) and seg.done(2.0)
    q = np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    assert np.allclose(quat_rotate(q, [1, 0, 0]), [0, 1, 0])
    assert np.allclose(quat_multiply(q, q), [0, 0, 1, 0])
