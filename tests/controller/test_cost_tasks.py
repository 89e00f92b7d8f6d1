"""The tasks as classes (cost_tasks.py): the fused sums of the 1 kHz path equal them task by task,
the controller on ``backend: python`` steps as the fused one, and a new task plugs in by name."""

from __future__ import annotations

import numpy as np
import pytest
from controller_plant import closed_loop, law_weights, start_pose

from services.common.config import load_config
from services.controller import cost_tasks
from services.controller.controller import QPController


def random_inputs(cfg, rng):
    q = np.array(cfg.robot.q_ready) + rng.uniform(-0.2, 0.2, 7)
    return (q, rng.uniform(-0.5, 0.5, 7), rng.normal(size=7), rng.normal(size=6) * 3.0,
            (np.array([0.4, 0.1, 0.5]), np.array([1.0, 0.0, 0.0, 0.0])), law_weights(cfg, rng),
            rng.uniform(0.0, 3.0, 6))


@pytest.mark.parametrize("form", ["consistent", "printed"])
def test_the_fused_sums_are_the_tasks_summed_one_by_one(cfg, rng, form):
    """StackedTasks (in L, in a few products) gives QP 24a's and 24b's H and c of the task classes
    (in W, eq. 8's weights as full matrices), and the reported eq. 8 diagonals and FC's f_ctc."""
    ctl = QPController(load_config(overrides={"controller": {"ac_form": form}}))
    tasks_a = cost_tasks.build_tasks(cfg.controller.tasks_a, ctl, cost_tasks.ACCELERATION)
    tasks_b = cost_tasks.build_tasks(cfg.controller.tasks_b, ctl, cost_tasks.WRENCH)
    ctl.blender.beta = 0.0
    for _ in range(3):
        r = ctl.step(*random_inputs(cfg, rng))
        s = ctl.step_state()
        Ha, ca, Hb, cb = np.zeros((7, 7)), np.zeros(7), np.zeros((6, 6)), np.zeros(6)
        cost_tasks.assemble(tasks_a, s, Ha, ca)
        cost_tasks.assemble(tasks_b, s, Hb, cb)
        np.testing.assert_allclose(ctl.qp_a.H, Ha, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ctl.qp_a.c, ca, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ctl.qp_b.H, Hb, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ctl.qp_b.c, cb, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(r.weights_W_diag, np.diagonal(s.w, axis1=1, axis2=2), atol=1e-12)
        np.testing.assert_allclose(r.f_ctc, s.f_ctc, atol=1e-12)


def test_the_python_backend_steps_as_the_fused_one(cfg, rng):
    """In a closed loop (a Pinocchio plant, a target 6 cm away, an operator's push, a sensed contact
    that comes and goes, the law's weights changing every 10 steps) the two backends give the same
    torque within 1e-9 at every step."""
    fused = QPController(cfg)
    python = QPController(load_config(overrides={"controller": {"backend": "python"}}))
    worst = 0.0
    for _, (a, b) in closed_loop(cfg, rng, (fused, python)):
        worst = max(worst, float(np.abs(a.tau - b.tau).max()))
        assert a.status_a == b.status_a and a.fallback == b.fallback is False
    assert worst <= 1e-9, worst
    assert np.linalg.norm(fused.model.p - start_pose(cfg)[0]) > 0.01   # the loop moved the tool


class HeldJointAcceleration(cost_tasks.CostTask):
    """A toy task: ``gain ||qdd - target||^2`` (QP 24a)."""

    def __init__(self, target, gain):
        self.target, self.gain = np.asarray(target, dtype=float), float(gain)

    def terms(self, s):
        return None, self.target, self.gain


def test_a_new_task_is_a_class_and_a_name_in_the_config(cfg, monkeypatch):
    target = np.array([0.5, -0.4, 0.3, -0.2, 0.1, 0.2, -0.3])
    monkeypatch.setitem(cost_tasks.TASKS, "held_joint_acceleration",
                        lambda ctl: HeldJointAcceleration(target, 1e6))
    names = [*cfg.controller.tasks_a, "held_joint_acceleration"]
    ctl = QPController(load_config(overrides={"controller": {"backend": "python", "tasks_a": names}}))
    plain = QPController(load_config(overrides={"controller": {"backend": "python"}}))
    q = np.array(cfg.robot.q_ready)
    args = (q, np.zeros(7), np.zeros(7), np.zeros(6), None)
    assert np.abs(ctl.step(*args).qdd_star - target).max() < 1e-3      # the toy task decides
    assert np.abs(plain.step(*args).qdd_star - target).max() > 0.1     # without it: the others


def test_a_task_named_wrong_is_a_clear_error(cfg):
    with pytest.raises(ValueError, match="unknown task 'ikk'"):
        QPController(load_config(overrides={"controller": {"backend": "python", "tasks_a": ["ikk"]}}))
    with pytest.raises(ValueError, match="belongs to QP 24b"):
        QPController(load_config(overrides={"controller": {"backend": "python", "tasks_a": ["admittance"]}}))
    with pytest.raises(ValueError, match="set controller.backend: python"):
        QPController(load_config(overrides={"controller": {"tasks_a": ["ik", "tikhonov"]}}))
