"""The controller node's messages: ``controller/status`` at 100 Hz carries what the contact force did
at 1 kHz in between (its peak and its peak 10 ms mean), and the joints of its step."""

from __future__ import annotations

import numpy as np

from a3cqp.v1 import control_pb2
from services.common.config import load_config
from services.controller.controller import QPController
from services.controller.messages import ContactPeaks, status_message


def test_a_one_step_impulse_shows_at_1_khz_and_as_a_tenth_of_it_over_10_ms():
    peaks = ContactPeaks(10)
    forces = [20.0] * 30 + [120.0] + [20.0] * 29
    taken = []
    for k, f in enumerate(forces):
        peaks.add([0.0, 0.6 * f, -0.8 * f])  # |f| = f, along no axis in particular
        if k % 10 == 9:
            taken.append(peaks.take())
    assert [round(p, 9) for p, _ in taken] == [20.0, 20.0, 20.0, 120.0, 20.0, 20.0]
    assert max(m for _, m in taken) == 30.0  # the window slides across the statuses
    assert taken[0][1] == 20.0


def test_a_new_episode_starts_an_empty_window():
    peaks = ContactPeaks(10)
    for _ in range(10):
        peaks.add([50.0, 0.0, 0.0])
    peaks.reset()
    for _ in range(5):
        peaks.add([10.0, 0.0, 0.0])
    assert peaks.take() == (10.0, 0.0)  # five steps: no 10 ms mean yet, none of the last episode's


def test_the_status_carries_the_joints_and_the_peaks():
    cfg = load_config()
    ctl = QPController(cfg)
    q = np.array(cfg.robot.q_ready, dtype=float)
    r = ctl.step(q, np.zeros(7), np.zeros(7), np.zeros(6), None)
    msg = status_message(10, 0.01, r, ctl.model, "insert", 3, None, (42.0, 21.0))
    back = control_pb2.ControllerStatus.FromString(msg.SerializeToString())
    assert np.allclose(back.q, q) and back.contact_force_peak == 42.0
    assert back.contact_force_peak_10ms == 21.0 and back.episode == 3 and back.stamp.step == 10
