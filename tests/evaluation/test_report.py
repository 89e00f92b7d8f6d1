"""Campaign tables and figures from trial rows (no stack needed)."""

import csv
import math
from statistics import NormalDist

import numpy as np
import pytest

from a3cqp.v1 import job_pb2
from evaluation import report
from evaluation.campaign import (
    TrialSpec,
    collision_threshold,
    contact_peaks,
    draw_trials,
    fc_force_error_pct,
    fixture_pose,
    polish_row,
    stratified_tilts,
)
from services.common.config import load_config


def rows(n=6):
    out = []
    for i in range(n):
        ok = i % 3 != 2
        out.append({"trial": i, "seed": i, "success": int(ok),
                    "insertion_time_s": 2.0 + 0.1 * i if ok else math.nan,
                    "translation_misalignment_mm": 5.0 + i, "rotation_misalignment_deg": 1.0 + 0.1 * i,
                    "peak_contact_force_n": 10.0 + i, "peak_contact_force_10ms_n": 8.0 + i,
                    "operator_effort_n": 0.5, "power_violations": i,
                    "reason": "" if ok else "insertion timeout", "_series": [], "_truth": []})
    return out


def test_table_vi_and_comparison(tmp_path):
    cfg = load_config()
    table = report.table_vi(rows(), cfg, "adaptive")
    assert "| this project | 6 | 4 | 66.7 % (30–90 %) |" in table and "20.0 | 20.5" in table
    assert "| paper | 26 insertions | 23 | 89 % (71–96 %)" in table
    assert "tilted by a seeded 3.66 ± 0.45°" in table and "| Conditions | |" in table
    text = report.comparison({"adaptive": rows(), "ik": rows(3)})
    assert "| adaptive | 4/6 (67 %, 30–90 %)" in text and "| ik | 2/3 (67 %, 21–94 %)" in text
    report.write_csv(rows(), tmp_path / "t.csv")
    parsed = list(csv.DictReader(open(tmp_path / "t.csv")))
    assert len(parsed) == 6 and parsed[2]["reason"] == "insertion timeout"
    report.fig6(rows(), tmp_path / "fig6.png")
    assert (tmp_path / "fig6.png").stat().st_size > 5000


def test_wilson_interval():
    assert report.wilson(0, 0) == (0.0, 1.0)
    low, high = report.wilson(100, 100)
    assert 0.96 < low < 0.97 and high == pytest.approx(1.0)  # 100/100 still allows 3.7 % failures
    low, high = report.wilson(23, 26)
    assert 0.70 < low < 0.72 and 0.95 < high < 0.97


def test_known_hole_trials_are_seeded_and_within_ranges():
    cfg = load_config()
    a, b = draw_trials(20, 7, cfg, "known-hole"), draw_trials(20, 7, cfg, "known-hole")
    assert a == b and a != draw_trials(20, 8, cfg, "known-hole")
    for t in a:
        assert t.belief is None  # the job is told where the hole is
        assert math.hypot(*t.offset[:2]) <= cfg.job.eval.max_offset + 1e-12
        assert math.degrees(math.hypot(*t.offset[3:])) <= cfg.job.eval.max_tilt_deg + 1e-9
        assert cfg.job.eval.tolerance_min <= t.tolerance <= cfg.job.eval.tolerance_max
        assert math.hypot(*t.approach_error[:2]) <= cfg.job.eval.max_approach_error + 1e-12
    mouth, quat = fixture_pose(cfg, (0.01, 0.0, 0.0, 0.0, 0.0))
    assert np.allclose(mouth[:2], np.array(cfg.sim.peg.hole_xy) + [0.01, 0])
    assert np.allclose(quat, [0, 0, 0, 1])


def test_paper_trials_hide_the_hole_and_draw_table_vi_misalignments():
    cfg = load_config()
    trials = draw_trials(400, 0, cfg)
    assert trials == draw_trials(400, 0, cfg)
    assert all(t.belief == (0.0,) * 5 for t in trials)  # the job knows only the nominal pose
    assert max(math.hypot(*t.offset[:2]) for t in trials) <= cfg.sim.peg.position_error + 1e-12
    tilt = np.degrees([math.hypot(*t.offset[3:]) for t in trials])
    error = 1e3 * np.array([math.hypot(*t.approach_error[:2]) for t in trials])
    assert abs(tilt.mean() - 3.66) < 0.1 and abs(tilt.std() - 0.45) < 0.1
    assert abs(error.mean() - 12.3) < 0.8 and abs(error.std() - 4.24) < 0.8
    assert all(t.approach_error[2:] == (0.0, 0.0) for t in trials)


def test_campaign_tilts_are_stratified_and_a_shorter_campaign_has_the_same_first_trials():
    """Each block of ten trials draws one tilt per stratum of the normal, so 100 trials reproduce
    its spread for any seed (a plain draw's sample spread strays by 7 % (1 s.d.) at 100 trials)."""
    peg = load_config().sim.peg
    for seed in range(20):
        tilt = np.degrees(stratified_tilts(100, seed, peg))
        assert abs(tilt.mean() / peg.tilt_deg - 1) < 0.02
        assert abs(tilt.std(ddof=1) / peg.tilt_sd_deg - 1) < 0.15
    block = np.degrees(stratified_tilts(10, 0, peg))  # one per decile of N(3.66, 0.45)
    deciles = np.array([NormalDist(peg.tilt_deg, peg.tilt_sd_deg).inv_cdf(k / 10) for k in range(1, 10)])
    assert sorted(np.searchsorted(deciles, block)) == list(range(10))
    assert stratified_tilts(12, 3, peg) == stratified_tilts(100, 3, peg)[:12]
    cfg = load_config()
    assert draw_trials(12, 0, cfg) == draw_trials(100, 0, cfg)[:12]


def test_polishing_row_metrics():
    spec = TrialSpec(0, 1, (0.0,) * 5, 0.01, (0.0,) * 4)
    sample = lambda phase, fz, fd, fo: (1, 0.0, np.tile([0, 0, 1.0], 6), np.array([0, 0, fd, 0, 0, 0]),  # noqa: E731
                                        np.zeros(6), np.array([0, 0, fz, 0, 0, 0]),
                                        np.array([fo, 0, 0, 0, 0, 0]), phase, 0)
    status = [sample("polish", -10.0, 8.0, 0.0)] * 4 + [sample("polish", 0.0, 8.0, 0.0)] * 4 \
        + [sample("guided", 0.0, 0.0, 12.0)] * 2
    events = [job_pb2.JobEvent(kind=job_pb2.JobEvent.PHASE, phase="hold")]
    row = polish_row(spec, job_pb2.JobEvent(kind=job_pb2.JobEvent.PHASE, phase="done"), status, [], events)
    row.update(contact_peaks([(10.0, 10.0)] * 2))
    assert row["force_rms_error_n"] == 2.0 and row["time_in_contact"] == 0.5
    assert row["relocations"] == 1 and row["operator_effort_n"] == 12.0 and row["success"] == 1
    assert "| 1 | 1 | 2.00 ± 0.00 |" in report.polishing_table([row], "adaptive")


def test_contact_peaks_of_a_trial_are_the_largest_its_statuses_carry():
    peaks = contact_peaks([(20.0, 20.0, "approach"), (120.0, 30.0, "insert"), (25.0, 22.0, "inserted")])
    assert peaks == {"peak_contact_force_n": 120.0, "peak_contact_force_10ms_n": 30.0,
                     "peak_contact_force_10ms_phase": "insert"}
    assert contact_peaks([])["peak_contact_force_n"] == 0.0
    assert contact_peaks([(20.0, 20.0)])["peak_contact_force_10ms_phase"] == ""


def test_trials_over_the_collision_threshold_are_counted_on_the_10ms_peak(tmp_path):
    cfg = load_config()
    threshold = collision_threshold(cfg)
    assert threshold == max(cfg.franka.upper_force_thresholds[:3]) == 60.0
    # one 1 kHz step far above the threshold is a rigid-contact spike, not what the reflex sees
    assert contact_peaks([(484.0, 59.9)], threshold)["over_collision_threshold"] == 0
    assert contact_peaks([(40.0, 40.0), (120.0, 60.5)], threshold)["over_collision_threshold"] == 1
    assert contact_peaks([], threshold)["over_collision_threshold"] == 0
    trials = rows(4)
    for row in trials:
        peak = (row["peak_contact_force_n"], row["peak_contact_force_10ms_n"])
        row.update(contact_peaks([peak], threshold))
    assert report.summary(trials, threshold)["trials_over_collision_threshold"] == 0
    over = dict(trials[1], **contact_peaks([(300.0, 99.0)], threshold))  # a synthetic trial over it
    trials[1] = over
    s = report.summary(trials, threshold)
    assert s["trials_over_collision_threshold"] == 1 and s["collision_threshold_n"] == 60.0
    assert s["peak_contact_force_10ms_n"] == 99.0
    assert "(1 of 4 trials above the real arm's 60 N collision threshold" in report.table_vi(trials, cfg, "a")
    text = report.comparison({"adaptive": trials}, threshold)
    assert "trials over the 60 N collision threshold (10 ms)" in text and "| 300.0 / 99.0 | 1 |" in text
    # the column survives the csv, and a csv from before it is judged on its 10 ms peak
    report.write_csv(trials, tmp_path / "t.csv")
    back = report.read_csv(tmp_path / "t.csv")
    assert [r["over_collision_threshold"] for r in back] == [0, 1, 0, 0]
    old = [{k: v for k, v in r.items() if k != "over_collision_threshold"} for r in back]
    assert report.trials_over_collision_threshold(old, threshold) == 1
    polish = [dict(r, force_rms_error_n=0.1, time_in_contact=1.0, relocations=3, joint_speed_share_max=0.3)
              for r in trials]
    table = report.polishing_table(polish, "adaptive", threshold)
    assert "Trials over the 60 N collision threshold (10 ms peak) |" in table
    assert table.splitlines()[4].endswith("| 1 |")
    assert "| 300.0 / 99.0 | 1 | 30 % |" in report.polishing_comparison({"adaptive": polish}, threshold)


def test_fc_force_error_counts_steady_fc_contact_only():
    clock = iter(range(1000))

    def sample(w3z, f_d, f_z, z=0.3):
        w = np.tile([1.0, 0.0, 0.0], 6)
        w[6:9] = [1.0 - w3z, 0.0, w3z]
        return (1, 0.01 * next(clock), w, np.array([0, 0, f_d, 0, 0, 0]), np.zeros(6),
                np.array([0, 0, -f_z, 0, 0, 0]), np.zeros(6), "insert", 0, np.array([0.3, 0.0, z]))
    steady = [sample(1.0, 10.0, 11.0) for _ in range(5)]
    ramp = [sample(1.0, 10.0 + k, 30.0) for k in range(1, 6)]  # f_d still moving: left out
    sliding = [sample(1.0, 10.0, 3.0, z=0.3 - 0.001 * k) for k in range(1, 6)]  # 0.1 m/s down the bore
    ik = [sample(0.0, 10.0, 40.0) for _ in range(5)]  # IK presses: left out
    assert fc_force_error_pct(steady + ramp + sliding + ik) == 10.0
    assert math.isnan(fc_force_error_pct(ik))


def test_polishing_figure_and_comparison(tmp_path):
    from a3cqp.v1 import state_pb2

    spec = TrialSpec(0, 1, (0.0,) * 5, 0.01, (0.0,) * 4)
    w = np.tile([0, 0, 1.0], 6)
    status = [(1, 0.01 * k, w, np.array([0, 0, 20.0, 0, 0, 0]), np.zeros(6),
               np.array([0, 0, -20.0 + 0.1 * (k % 3), 0, 0, 0]), np.zeros(6),
               "guided" if 40 <= k < 60 else "polish", k, np.zeros(3)) for k in range(100)]
    truth = [state_pb2.Truth(in_contact=True, tip_on_plate_xy=[0.03 * np.cos(k / 10), 0.03 * np.sin(k / 10)])
             for k in range(100)]
    row = polish_row(spec, job_pb2.JobEvent(kind=job_pb2.JobEvent.PHASE, phase="done"), status, truth, [])
    row.update(contact_peaks([(20.0, 20.0)] * 10))
    report.fig8(row, tmp_path / "fig8.png")
    assert (tmp_path / "fig8.png").stat().st_size > 10000
    text = report.polishing_comparison({"adaptive": [row], "ik": [row]})
    assert "| adaptive | 1/1 |" in text and "| ik | 1/1 |" in text


def test_trial_rows_survive_a_round_trip_through_the_csv(tmp_path):
    path = tmp_path / "trials.csv"
    assert report.read_csv(path) == []
    first, *rest = rows(3)
    report.write_csv([first], path)
    for row in rest:
        report.append_csv(row, path)  # a campaign appends each trial as it finishes
    back = report.read_csv(path)
    assert [r["trial"] for r in back] == [0, 1, 2] and back[2]["reason"] == "insertion timeout"
    assert math.isnan(back[2]["insertion_time_s"]) and back[0]["insertion_time_s"] == 2.0
    assert report.summary(back)["successes"] == report.summary(rows(3))["successes"]
