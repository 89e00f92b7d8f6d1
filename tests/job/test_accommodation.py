"""The peg's accommodation in the bore: the job's target yields to the sensed side wrench."""

import numpy as np

from services.common.config import load_config
from services.common.trajectory import quat_rotate
from services.job.accommodation import Accommodation
from services.job.node import make_job, nominal_fixture

HOME = np.array([0.307, 0.0, 0.457])
AXIS = np.array([0.0, 0.0, 1.0])


def drive(acc, wrench, seconds, dt=0.01):
    for k in range(int(round(seconds / dt)) + 1):
        acc.update(k * dt, np.asarray(wrench, dtype=float))


def test_the_target_moves_along_the_side_force_and_turns_about_the_moment():
    pcfg = load_config().job.peg
    acc = Accommodation(pcfg, AXIS)
    drive(acc, [4.0, -2.0, -20.0, 0.1, 0.3, 0.5], 0.2)
    # perpendicular to the bore's axis only: the axial force and the twist about the axis are FC's
    assert acc.shift[2] == 0.0 and acc.tilt[2] == 0.0
    np.testing.assert_allclose(acc.shift[:2], pcfg.align_gain * 0.2 * np.array([4.0, -2.0]), rtol=1e-9)
    np.testing.assert_allclose(acc.tilt[:2], pcfg.align_gain_rot * 0.2 * np.array([0.1, 0.3]), rtol=1e-9)
    # the quaternion turns the tool axis about the moment's direction (yielding to it)
    turned = quat_rotate(acc.quaternion(), -AXIS)
    assert np.isclose(np.linalg.norm(turned), 1.0)
    assert np.degrees(np.arccos(-turned[2])) > 0.0


def test_shift_and_tilt_stay_within_their_bounds_and_reset_forgets_them():
    pcfg = load_config().job.peg
    acc = Accommodation(pcfg, AXIS)
    drive(acc, [50.0, 50.0, 0.0, 5.0, -5.0, 0.0], 30.0)
    assert np.isclose(np.linalg.norm(acc.shift), pcfg.align_max_shift)
    assert np.isclose(np.degrees(np.linalg.norm(acc.tilt)), pcfg.align_max_tilt_deg)
    acc.reset()
    assert not acc.shift.any() and not acc.tilt.any()
    np.testing.assert_array_equal(acc.quaternion(), [0.0, 0.0, 0.0, 1.0])


def test_a_pause_does_not_count_as_accommodation_time():
    acc = Accommodation(load_config().job.peg, AXIS)
    acc.update(0.0, np.array([10.0, 0, 0, 0, 0, 0]))
    acc.hold()
    acc.update(5.0, np.array([10.0, 0, 0, 0, 0, 0]))  # the first tick after a pause starts a new interval
    assert not acc.shift.any()


def test_in_the_bore_the_job_yields_to_the_side_wrench_and_forgets_it_in_free_space():
    """A robot that tracks x_d exactly; once the tip is in the bore a wall pushes it sideways with
    10 N and tilts it with 1 N m: the insertion's target shifts along the push and its orientation
    turns, while above the mouth nothing is accommodated, and the return leg starts untilted."""
    cfg = load_config(overrides={"job": {"cycles": 1, "peg": {"insertions": 2}}})
    job = make_job("peg-in-hole", cfg, HOME, nominal_fixture("peg-in-hole", cfg))
    pcfg = cfg.job.peg
    wrench = np.array([10.0, 0.0, -20.0, 0.0, 1.0, 0.0])
    tcp, seen = HOME.copy(), {}
    for k in range(4000):
        t = k * 0.01
        in_bore = job.phase == "insert" and job.depth(tcp) > pcfg.align_depth
        state = job.update(t, tcp, 0.0, 20.0 if in_bore else 0.0, wrench if in_bore else np.zeros(6))
        if state.phase == "insert" and job.depth(tcp) < 0.0:
            assert not job.accommodation.shift.any()  # above the mouth: the taught path, untouched
        if in_bore and state.phase == "insert":
            seen["shift"] = job.accommodation.shift.copy()
            seen["tilt"] = state.tilt.copy()
            seen["offset"] = np.asarray(state.target) - job.segment.at(t)
        if state.phase == "inserted":
            break
        tcp = np.asarray(state.target, dtype=float)
    assert state.phase == "inserted"
    assert seen["shift"][0] > 0.0 and seen["shift"][1] == 0.0 and seen["shift"][2] == 0.0
    np.testing.assert_allclose(seen["offset"], seen["shift"])  # the target is the path plus the shift
    assert seen["tilt"][1] > 0.0 and seen["tilt"][3] < 1.0  # turned about +y, with the moment
    # the operator pulls the peg out and lets go; on the return leg, in free space, the
    # accommodation is forgotten
    t0 = t
    while job.depth(tcp) > -0.01:
        t0 += 0.01
        state = job.update(t0, tcp, 20.0, 0.0, np.zeros(6))
        tcp = tcp + 0.002 * job.axis
    returning = []
    for _ in range(int(cfg.job.release_s / 0.01) + 5):
        t0 += 0.01
        state = job.update(t0, tcp, 0.0, 0.0, np.zeros(6))
        returning += [state] if state.phase == "return" else []
    assert returning
    np.testing.assert_array_equal(returning[0].tilt, [0.0, 0.0, 0.0, 1.0])
