"""The safety limits behind one interface: every limit class is a ``Limit``, and a new limit is one class
added to the controller's list, whose box or rows then tighten its QP."""

import inspect

import numpy as np
import pytest
from controller_plant import PinPlant, run, target_of, tcp_pose

from services.controller import limits
from services.controller.controller import QPController
from services.controller.limit_interface import (
    COMMAND,
    QP_ACCELERATION,
    QP_WRENCH,
    Inequalities,
    Limit,
    LimitSet,
)

IK = np.tile([1.0, 0.0, 0.0], (6, 1))
AC = np.tile([0.0, 1.0, 0.0], (6, 1))


class JointAccelerationCap(Limit):
    """A toy limit: |qdd_0| <= cap on QP 24a."""

    def __init__(self, cap: float, n: int = 7):
        self._ineq = Inequalities(np.full(n, -np.inf), np.full(n, np.inf))
        self._ineq.lb[0], self._ineq.ub[0] = -cap, cap
        self.calls = 0

    def inequalities(self, ctx):
        self.calls += 1
        self._ineq.unchanged = self.calls > 1
        return self._ineq


class PushCap(Limit):
    """A toy limit: one row f_y <= cap on QP 24b, always acting."""

    stage, has_box, n_rows = QP_WRENCH, False, 1

    def __init__(self, cap: float):
        self._ineq = Inequalities(G=np.zeros((1, 6)), h=np.array([cap]))
        self._ineq.G[0, 1] = 1.0

    def inequalities(self, ctx):
        return self._ineq


def _controller(cfg):
    ctl = QPController(cfg)
    ctl.blender.beta = 0.0
    return ctl


def test_every_limit_class_implements_the_interface(cfg):
    classes = [c for _, c in inspect.getmembers(limits, inspect.isclass) if c.__module__ == limits.__name__]
    assert {c.__name__ for c in classes} == {"JointAccelerationLimit", "WrenchLimit", "FrictionCone",
                                             "ToolSpeedLimit"}
    for c in classes:
        assert issubclass(c, Limit) and not inspect.isabstract(c), c
        assert c.stage in (QP_ACCELERATION, QP_WRENCH, COMMAND), c
    ctl = _controller(cfg)
    assert {type(lim) for lim in ctl.limits} == set(classes)  # friction_cone on: all four in the list
    assert ctl.limits_a.limits == (ctl.joint_limit,)
    assert ctl.limits_b.limits == (ctl.wrench_limit, ctl.cone) and ctl.qp_b_rows.n_ineq == 4
    assert ctl.limits_command.limits == (ctl.speed_limit,)


def test_a_new_box_limit_tightens_qp_24a(cfg):
    """IK toward a target 10 cm away asks for more than 0.5 rad/s^2 on joint 0: with the toy cap in the
    list, QP 24a's box is the intersection and its solution keeps to it."""
    ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    x_d = target_of(p0 + np.array([0.0, 0.1, 0.0]), R0)
    free = run(ctl, plant, 5, x_d, IK, record=lambda r, pl: abs(r.qdd_star[0]))
    assert max(free) > 1.0
    cap = JointAccelerationCap(0.5)
    ctl.add_limit(cap)
    assert ctl.limits_a.limits == (ctl.joint_limit, cap)
    jl, qa = ctl.joint_limit, ctl.qp_a
    capped = run(ctl, plant, 20, x_d, IK, record=lambda r, pl: (r.qdd_star[0], qa.x_l.copy(), qa.x_u.copy(),
                                                                jl.lb.copy(), jl.ub.copy()))
    assert cap.calls == 20
    for qdd0, x_l, x_u, lb, ub in capped:
        assert abs(qdd0) <= 0.5 + 1e-9
        np.testing.assert_array_equal(x_l, np.maximum(lb, cap._ineq.lb))
        np.testing.assert_array_equal(x_u, np.minimum(ub, cap._ineq.ub))


def test_a_new_row_limit_tightens_qp_24b(cfg):
    """A push along y in AC asks QP 24b for f_y ~ the push; the toy row f_y <= 2 N holds it there (the QP
    with rows is then solved every step, the friction cone's rows kept as 0 <= 1 out of contact)."""
    ctl = _controller(cfg)
    plant = PinPlant(cfg.robot, cfg.robot.q_ready)
    p0, R0 = tcp_pose(ctl, plant.q)
    F = np.array([0.0, 10.0, 0.0, 0.0, 0.0, 0.0])
    free = run(ctl, plant, 20, target_of(p0, R0), AC, force_W=F, record=lambda r, pl: r.f_star[1])
    assert max(free) > 4.0
    ctl.add_limit(PushCap(2.0))
    assert ctl.qp_b_rows.n_ineq == 5
    capped = run(ctl, plant, 20, target_of(p0, R0), AC, force_W=F,
                 record=lambda r, pl: (r.f_star[1], ctl.qp_b is ctl.qp_b_rows, r.fallback))
    for f_y, with_rows, fallback in capped:
        assert with_rows and not fallback
        assert f_y <= 2.0 + 1e-6
    np.testing.assert_array_equal(ctl.limits_b.G[:4], 0.0)  # the cone, out of contact


def test_a_stage_takes_only_what_its_projection_solves():
    class SecondRow(PushCap):
        stage = COMMAND

    with pytest.raises(ValueError, match="at most 1 rows"):
        LimitSet(COMMAND, [SecondRow(1.0), SecondRow(1.0)], 7, max_rows=1, box=False)
    with pytest.raises(ValueError, match="not on"):
        LimitSet(QP_ACCELERATION, [PushCap(1.0)], 7)
    with pytest.raises(ValueError, match="takes no box"):
        LimitSet(COMMAND, [type("CommandBox", (JointAccelerationCap,), {"stage": COMMAND})(1.0)], 7,
                 box=False)
