"""The job state machines on scripted robot motions (no bus, no simulator)."""

import numpy as np
import pytest

from services.common.config import load_config
from services.common.trajectory import Polyline, Segment, linear, min_jerk, quat_multiply, quat_rotate
from services.job.node import make_job, nominal_fixture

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


def run_cycle(job, steps=6000, dt=0.01, pull=True, pull_s=1.5, lift=0.06, contact_depth=None):
    """A robot tracking x_d with a lag; an operator who, 0.5 s after each "inserted", pulls the tool
    up by ``lift`` over ``pull_s`` (|f_ope| 20 N while pulling). ``contact_depth``: the sensed
    contact force reads 10 N once the tip is that deep below the believed mouth."""
    tcp, phases, events = HOME.copy(), [], []
    inserted_at = None
    for k in range(steps):
        t = k * dt
        phase = phases[-1] if phases else None
        pulling = pull and phase in ("inserted", "disengage") and inserted_at is not None \
            and 0.5 <= t - inserted_at < 0.5 + pull_s
        touching = contact_depth is not None and job.depth(tcp) > contact_depth
        state = job.update(t, tcp, 20.0 if pulling else 0.0, 10.0 if touching else 0.0)
        events += state.events
        if not phases or phases[-1] != state.phase:
            phases.append(state.phase)
            if state.phase == "inserted" and (len(phases) < 2 or phases[-2] != "disengage"):
                inserted_at = t
        if pulling:
            tcp = tcp + np.array([0.0, 0.0, lift / pull_s * dt])  # the robot follows the hand (AC)
        else:
            tcp = tcp + 0.2 * (np.array(state.target, dtype=float) - tcp)
        if job.finished:
            break
    return phases, events


def test_the_collaborative_cycle_of_fig_7():
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insertions": 2}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    phases, events = run_cycle(job)
    assert phases == ["home", "approach", "insert", "inserted", "disengage", "return", "insert", "inserted",
                      "disengage", "home", "done"]
    assert [e.kind for e in events].count("success") == 2 and "failure" not in [e.kind for e in events]
    assert job.disengagements == 2
    disengaged = [e for e in events if e.reason == "disengaged"]
    assert len(disengaged) == 2 and all(1.0 < e.duration_s < 3.0 for e in disengaged)


def test_without_an_operator_the_job_pulls_the_peg_out_itself():
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insertions": 2, "disengage_wait_s": 2.0}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    phases, events = run_cycle(job, pull=False)
    assert phases == ["home", "approach", "insert", "inserted", "retract", "return", "insert", "inserted",
                      "retract", "home", "done"]
    assert [e.reason for e in events if e.phase == "retract"] == ["no operator came"] * 2


def test_a_hand_that_lets_go_inside_the_bore_is_waited_for_again():
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insertions": 1}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    phases, events = run_cycle(job, steps=1500, pull_s=0.3, lift=0.002)  # 2 mm: still in the bore
    assert phases[-2:] == ["disengage", "inserted"]
    assert [e.reason for e in events if e.phase == "inserted"][-1] == "released inside the bore"


def test_an_insertion_is_timed_from_the_first_sensed_contact():
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insertions": 1}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    _, events = run_cycle(job, contact_depth=0.010)  # contact sensed only 10 mm inside the bore
    start = next(i for i, e in enumerate(events) if e.phase == "insert" and e.kind == "phase")
    success = next(e for e in events if e.kind == "success")
    # 10 mm of the 20 mm success depth at 10 mm/s: about 1 s, not the whole descent from the approach
    assert 0.7 < success.duration_s < 1.5 and start < events.index(success)


def test_each_cycle_draws_its_own_taught_approach_error():
    cfg = load_config(overrides={"job": {"cycles": 3, "peg": {"insertions": 1}}})
    rng = np.random.default_rng(0)
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg), rng=rng)
    approaches = []
    tcp = HOME.copy()
    inserted_at = None
    for k in range(30000):
        t = k * 0.01
        pulling = inserted_at is not None and 0.5 <= t - inserted_at < 2.0
        state = job.update(t, tcp, 20.0 if pulling else 0.0)
        if state.phase == "approach" and (not approaches or not np.allclose(approaches[-1], job.approach)):
            approaches.append(job.approach.copy())
        if state.phase == "inserted" and inserted_at is None:
            inserted_at = t
        elif state.phase not in ("inserted", "disengage"):
            inserted_at = None
        pulled = (state.phase in ("inserted", "disengage") and inserted_at is not None
                  and t - inserted_at >= 0.5)
        tcp = tcp + (np.array([0, 0, 0.04 * 0.01]) if pulled else 0.2 * (state.target - tcp))
        if job.finished:
            break
    assert job.finished and len(approaches) == 3
    errors = [np.linalg.norm((a - job.mouth)[:2]) * 1e3 for a in approaches]
    assert len({round(e, 3) for e in errors}) == 3 and all(0.0 < e < 30.0 for e in errors)


def test_peg_blocked_on_the_rim_times_out():
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insert_timeout_s": 2.0}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    mouth_z = cfg.sim.peg.mouth_height
    _, events = follow(job, 3000, lag=0.8, stop_at=mouth_z)  # never gets below the mouth
    failure = next(e for e in events if e.kind == "failure")
    assert failure.reason == "insertion timeout" and failure.phase == "insert"


def test_the_insertion_target_leads_a_blocked_peg_by_at_most_the_lead_along_the_bore():
    """A peg held on the rim above the mouth: x_d stays within ``insert_max_lead`` of the tip along
    the bore axis (it went down to the bore's bottom before); across the axis it goes its way."""
    cfg = load_config(overrides={"job": {"cycles": 1}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    lead = cfg.job.peg.insert_max_lead
    rim_z = cfg.sim.peg.mouth_height + 0.001
    tcp, leads, lateral = HOME.copy(), [], []
    for k in range(3000):
        state = job.update(k * 0.01, tcp)
        target = np.array(state.target, dtype=float)
        if state.phase == "insert":
            leads.append(job.depth(target) - job.depth(tcp))
            lateral.append(np.linalg.norm((target - job.mouth)[:2]))
        tcp = tcp + 0.2 * (target - tcp)
        tcp[2] = max(tcp[2], rim_z)  # the rim holds the tip
    assert leads and max(leads) <= lead + 1e-9 and max(leads) > 0.5 * lead
    assert lateral[-1] < 1e-3, "x_d did not stay on its way along the bore's axis"


def test_the_target_does_not_jump_when_the_insertion_succeeds():
    """A peg that lags x_d down the bore (FC's guarded slide): at the success depth x_d holds where
    it was, the lead-limited target, not the descent's own point further down."""
    cfg = load_config(overrides={"job": {"cycles": 1}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    tcp, last, jumps = HOME.copy(), None, []
    for k in range(6000):
        state = job.update(k * 0.01, tcp)
        target = np.array(state.target, dtype=float)
        if last is not None and state.phase == "inserted" and last[0] == "insert":
            jumps.append(np.linalg.norm(target - last[1]))
        last = (state.phase, target)
        if state.phase == "inserted":
            break
        # the tip lags: it moves at most 4 mm/s toward x_d (a slow slide), so the descent runs ahead
        step = target - tcp
        tcp = tcp + step * min(1.0, 4e-5 / max(np.linalg.norm(step), 1e-12))
    assert jumps and jumps[0] < 1e-3, jumps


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
