"""A peg-in-hole job (re)started with the peg already in the bore (the job process was killed
mid-insertion and restarted): it goes on from there, down the bore's axis or waiting for the
operator, instead of pulling the peg sideways toward the approach pose while FC presses it into the
bore (the arm then swung its elbow through the nullspace toward its joint limits)."""

import numpy as np

from services.common.config import load_config
from services.job.node import make_job, nominal_fixture


def restarted(depth: float, radial: float = 0.001):
    cfg = load_config(overrides={"job": {"cycles": 1}})
    fixture = nominal_fixture("peg-in-hole", cfg)
    tcp = fixture[0] + np.array([radial, 0.0, -depth])
    return make_job("peg-in-hole", cfg, tcp, fixture), tcp, cfg


def test_restarted_half_way_down_the_bore_goes_on_down_its_axis():
    job, tcp, cfg = restarted(0.012)
    state = job.update(0.0, tcp)
    assert state.phase == "insert" and state.events[0].reason == "started with the peg in the bore"
    targets = []
    for k in range(1, 300):
        state = job.update(0.01 * k, tcp, 0.0, 10.0)
        targets.append(np.asarray(state.target))
        tcp = targets[-1]
        if state.phase != "insert":
            break
    assert state.phase == "inserted", state.phase
    lateral = [np.linalg.norm(p[:2] - targets[0][:2]) for p in targets]
    assert max(lateral) < 2e-3, max(lateral)  # straight down, never toward the approach pose
    assert all(np.diff([p[2] for p in targets]) <= 1e-12)


def test_restarted_with_the_peg_inserted_waits_for_the_operator():
    job, tcp, cfg = restarted(0.022)
    assert job.depth(tcp) >= cfg.job.peg.success_depth
    state = job.update(0.0, tcp)
    assert state.phase == "inserted" and np.allclose(state.target, tcp)


def test_restarted_above_or_beside_the_bore_starts_from_home():
    for depth, radial in ((-0.01, 0.0), (0.002, 0.05)):  # above the mouth; below it, but off the block's bore
        job, tcp, _cfg = restarted(depth, radial)
        assert job.update(0.0, tcp).phase == "home"
