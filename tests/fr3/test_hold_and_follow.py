"""The controller drives franka-sim's FR3: it holds still, follows the peg-in-hole job's free-motion
targets with the agents deciding the weights, and runs the dashboard beside it; without an F/T
sensor (franka-sim has none) force control stays off and says so.

Tracking error stated: |x_d - x| of the tool tip at 100 Hz while the job moves it, p99 below 25 mm
and median below 3 mm (measured: 0.2-0.5 mm median, 8-17 mm p99 at the job's segment starts, on this
machine's 2 cores with the six agents beside)."""

from __future__ import annotations

import numpy as np
from fr3_helpers import start_controller

from services.common.keys import AXES

TRACKING_P50_MM = 3.0
TRACKING_P99_MM = 25.0


def test_holds_still_without_a_target(franka_sim, fr3_router, services, follow):
    controller = start_controller(services, fr3_router)
    follow.wait(lambda: any(s.state == "running" and s.cycles > 500 for s in follow.robot), 60,
                "a running loop")
    window = follow.wait_statuses(300, timeout=30)  # 3 s of the loop
    tcp = np.array([follow.tcp(s) for s in window])
    assert np.linalg.norm(tcp - tcp[0], axis=1).max() < 1e-3  # the tool stays within 1 mm
    q = np.array([s.q for s in window])
    assert np.abs(q - q[0]).max() < 0.02  # the nullspace posture settles slowly; no joint runs away
    last = follow.robot[-1]
    assert last.faults == 0 and not follow.faults
    assert not last.ft_available
    assert "no F/T measurement" in controller.output  # said once, clearly
    assert all(s.weights_local[3 * axis + 2] == 0.0 for s in window for axis in range(6))  # FC off


def test_follows_the_job_with_the_agents_and_the_dashboard(franka_sim, fr3_router, services, follow):
    controller = start_controller(services, fr3_router)
    agents = [services.start(["agent", "--axis", axis], fr3_router) for axis in AXES]
    for agent in agents:
        agent.wait_for_line("policy", timeout=120)
    services.start(["job", "peg-in-hole"], fr3_router).wait_for_line("waiting for", timeout=120)
    dashboard = services.start(["dashboard", "--port", "0"], fr3_router)
    follow.wait(lambda: any(len(s.target.position) == 3 and not s.safe_weights for s in follow.status[-20:]),
                60, "the job's targets under the agents' weights")
    window = follow.wait_statuses(800, timeout=60)  # 8 s of the job
    moving = [s for s in window if len(s.target.position) == 3]
    assert len(moving) > 600
    error_mm = 1e3 * np.array([np.linalg.norm(np.subtract(s.target.position, s.pose.position))
                               for s in moving])
    tcp = np.array([follow.tcp(s) for s in moving])
    assert np.linalg.norm(tcp - tcp[0], axis=1).max() > 0.02  # the job moved the tool by > 2 cm
    assert np.percentile(error_mm, 50) < TRACKING_P50_MM, np.percentile(error_mm, [50, 99])
    assert np.percentile(error_mm, 99) < TRACKING_P99_MM, np.percentile(error_mm, [50, 99])
    fresh = 1.0 - np.mean([s.safe_weights for s in window[-400:]])
    assert fresh > 0.9, (fresh, controller.output[-3000:])  # the agents answer: their weights are used
    assert not follow.faults
    dashboard.wait_for_line("dashboard: serving on", timeout=60)
    assert dashboard.proc.poll() is None
