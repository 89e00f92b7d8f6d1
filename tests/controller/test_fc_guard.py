"""FC's guarded speed (controller.fc_guard_speed, fc_guard_damping): a tool that FC drives through
free space along its pressed axis, a peg freed from the rim down its bore, moves no faster than about
the guard's speed, and a pressing tool that stands is pressed as before."""

import numpy as np

from services.common.config import load_config
from services.controller.tasks import ContactForceTask


def _fc(guard_speed: float, guard_damping: float) -> ContactForceTask:
    c = load_config().controller
    return ContactForceTask(c.contact_force, [0, 0, 1, 0, 0, 0], dt=1e-3,
                            damping=[c.fc_damping_lin] * 3 + [0.0] * 3, press_walls=False,
                            guard_speed=guard_speed, guard_damping=guard_damping)


def _slide(fc: ContactForceTask, mass: float = 3.6, friction: float = 8.0, seconds: float = 1.0) -> float:
    """A tool of ``mass`` along z pressed by f_d = 20 N (FC alone) that feels only ``friction``
    against its motion, from rest: its speed after ``seconds`` [m/s]."""
    f_d = np.array([0, 0, 20.0, 0, 0, 0])
    v = 0.0
    for _ in range(int(seconds / 1e-3)):
        f_env = np.array([0, 0, -friction if v > 0 else 0.0, 0, 0, 0])
        f = fc.update_local(f_env, f_d, np.array([0, 0, v, 0, 0, 0]))[2]
        v += (f + f_env[2]) / mass * 1e-3
    return v


def test_a_freed_tool_slides_at_about_the_guarded_speed():
    c = load_config().controller
    unguarded = _slide(_fc(0.0, 0.0))
    guarded = _slide(_fc(c.fc_guard_speed, c.fc_guard_damping))
    assert abs(unguarded - 12.0 / c.fc_damping_lin) < 1e-3        # (f_d - friction) / c_f = 30 mm/s
    expected = c.fc_guard_speed + (12.0 - c.fc_damping_lin * c.fc_guard_speed) / (
        c.fc_damping_lin + c.fc_guard_damping)
    assert abs(guarded - expected) < 1e-3 and guarded < 0.6 * unguarded
    assert _slide(_fc(c.fc_guard_speed, c.fc_guard_damping), mass=1.6) < 0.02   # a light arm: no ringing


def test_below_the_guarded_speed_the_press_is_unchanged():
    c = load_config().controller
    f_env, f_d = np.array([0, 0, -20.0, 0, 0, 0]), np.array([0, 0, 20.0, 0, 0, 0])
    for v in (0.0, 0.004, -0.0049):
        xdot = np.array([0, 0, v, 0, 0, 0])
        plain = _fc(0.0, 0.0).update_local(f_env, f_d, xdot).copy()
        guarded = _fc(c.fc_guard_speed, c.fc_guard_damping).update_local(f_env, f_d, xdot)
        np.testing.assert_array_equal(plain, guarded)


def test_the_guard_drags_against_the_motion_either_way():
    c = load_config().controller
    f_env, f_d = np.array([0, 0, -20.0, 0, 0, 0]), np.array([0, 0, 20.0, 0, 0, 0])
    for v in (0.03, -0.03):
        plain = _fc(0.0, 0.0).update_local(f_env, f_d, np.array([0, 0, v, 0, 0, 0]))[2]
        guarded = _fc(c.fc_guard_speed, c.fc_guard_damping).update_local(f_env, f_d,
                                                                         np.array([0, 0, v, 0, 0, 0]))[2]
        assert abs((plain - guarded) - c.fc_guard_damping * (abs(v) - c.fc_guard_speed) * np.sign(v)) < 1e-9
