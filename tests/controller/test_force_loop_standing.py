"""FC's force loop runs only where the tool stands along the pressed axis (controller.fc_ki_max_speed)."""

import numpy as np

from services.common.config import load_config
from services.controller.tasks import ContactForceTask


def _slide(ki_max_speed: float, speed: float, seconds: float = 1.0) -> float:
    """A tool pressing along z at f_d = 20 N (FC owns z alone) that feels 6 N along z (a peg sliding
    down a bore: only the walls' friction) while moving at ``speed``: the loop's correction after
    ``seconds``."""
    fc = ContactForceTask(2.0, [0, 0, 1, 0, 0, 0], ki=10.0, dt=1e-3, damping=[400.0] * 3 + [0.0] * 3,
                          press_walls=False, ki_max_speed=ki_max_speed)
    fc.share[:] = 1.0
    f_d = np.array([0, 0, 20.0, 0, 0, 0])
    f_env = np.array([0, 0, -6.0, 0, 0, 0])
    xdot = np.array([0, 0, speed, 0, 0, 0])
    for _ in range(int(seconds / 1e-3)):
        fc.update_local(f_env, f_d, xdot)
    return float(fc.correction[2])


def test_the_loop_does_not_wind_up_against_friction_while_the_tool_slides():
    """Without the speed gate the loop reads the walls' 6 N as too little press and raises it to
    2 f_d = 40 N, which drove a freed peg onto the bore's bottom at 80 mm/s; with it the press stays f_d."""
    assert _slide(0.0, 0.05) == 20.0                        # always on: wound up to its +f_d bound
    assert abs(_slide(0.005, 0.05)) < 1e-9                  # sliding at 50 mm/s: no correction
    assert _slide(0.005, 0.0) == 20.0                       # standing: the loop runs as before
    assert _slide(0.005, 0.004) == 20.0


def test_the_configured_gate_lies_between_a_standing_and_a_sliding_tool():
    c = load_config().controller
    assert 0.0 < c.fc_ki_max_speed < 0.02                    # a bore slide runs at 30-80 mm/s
