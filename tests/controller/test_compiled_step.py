"""The compiled step (``controller.backend: compiled``, native/) against its Python reference: the
recorded fingerprint of the simulator's polishing scene, random states task by task (each task
class's terms on the compiled step's state) and on the QPs' terms and the torque, a closed loop on a
Pinocchio plant, and no heap allocation per step."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from controller_plant import closed_loop, law_weights, start_pose, target_of, tcp_pose
from fingerprint import FIXTURE, OUTPUTS, replay

from services.common.config import load_config
from services.controller import cost_tasks
from services.controller.compiled import CompiledController
from services.controller.controller import QPController, make_controller

ROOT = Path(__file__).resolve().parents[2]
TOL = 1e-9


def test_the_default_backend_is_the_compiled_step(cfg):
    ctl = make_controller(cfg)
    assert isinstance(ctl, CompiledController)
    fused = load_config(overrides={"controller": {"backend": "fused"}})
    assert isinstance(make_controller(fused), QPController)
    with pytest.raises(NotImplementedError, match="controller.backend: fused"):
        ctl.add_limit(object())
    with pytest.raises(ValueError, match="backend: python"):
        CompiledController(load_config(overrides={"controller": {"tasks_a": ["ik", "tikhonov"]}}))


def test_the_compiled_step_replays_the_recorded_fingerprint(cfg):
    """1500 recorded steps of the simulator (approach, FC pressing on the plate with the cone of eq. 9,
    AC sliding, two stale windows of the agents): the compiled step gives the recorded torque,
    qdd*, f*, f_env^L, f_ctc and weights within 1e-9 at every step, and so does the Python step
    (else the recording is stale: regenerate it with tests/controller/fingerprint.py)."""
    data = dict(np.load(FIXTURE))
    in_contact = np.abs(data["f_env_L"][:, 2]) > cfg.controller.contact_force
    assert in_contact.sum() > 300 and data["fresh"].sum() < len(data["fresh"])  # what it exercises
    for ctl, who in ((CompiledController(cfg), "compiled"),
                     (QPController(load_config(overrides={"controller": {"backend": "fused"}})), "python")):
        worst = dict.fromkeys(OUTPUTS, 0.0)
        for k, r in replay(ctl, data):
            for name in OUTPUTS:
                worst[name] = max(worst[name], float(np.abs(getattr(r, name) - data[name][k]).max()))
            assert not r.fallback, (who, k)
        assert max(worst.values()) <= TOL, (who, worst)


def compiled_step_state(core) -> cost_tasks.StepState:
    """The compiled step's last state as the task classes read it."""
    d = core.task_state()
    model = SimpleNamespace(**{k: d[k] for k in ("q", "dq", "p", "R", "J", "Jdqd", "xdot", "B", "Lam",
                                                "Lam_inv")})
    return cost_tasks.StepState.of(model, d["e_x"], d["qdd_d"], d["f_ext"], d["f_env_L"], d["f_ctc_L"],
                                   d["weights_L"])


def relative_difference(mine, ref) -> float:
    """max |mine - ref| over max(1, max |ref|) (a number or an array; None only beside None)."""
    if ref is None or mine is None:
        assert mine is None and ref is None
        return 0.0
    return float(np.abs(np.asarray(mine) - ref).max()) / max(1.0, float(np.abs(ref).max()))


def test_random_states_give_the_task_terms_and_the_torque_of_the_task_classes(cfg, rng):
    """300 random states (q within ±0.4 rad of the ready pose, velocities, pushes, sensed wrenches
    that touch or not, the law's weights, f_d, targets up to 10 cm away; a reset halfway) on the
    compiled step and on the task classes (``backend: python``): task by task, the (A, b, W) of each
    task of QP 24a and 24b on the compiled step's state and on the Python one's; QP 24a's and 24b's
    H and c, QP 24a's box, FC's f_ctc and the torque; all within 1e-9 at every step."""
    compiled = CompiledController(cfg)
    python = QPController(load_config(overrides={"controller": {"backend": "python"}}))
    tasks = [*python.tasks_a, *python.tasks_b]
    q0 = np.array(cfg.robot.q_ready)
    p0, R0 = tcp_pose(python, q0)
    worst = dict.fromkeys(("H_a", "c_a", "H_b", "c_b", "box", "f_ctc", "tau"), 0.0)
    for k in range(300):
        if k == 150:
            compiled.reset()
            python.reset()
        q = q0 + rng.uniform(-0.4, 0.4, 7)
        f_env = rng.normal(size=6) * (8.0 if rng.random() < 0.5 else 1.0)
        x_d = target_of(p0 + rng.uniform(-0.1, 0.1, 3), R0)
        args = (q, rng.uniform(-0.8, 0.8, 7), rng.normal(size=7) * 2.0, f_env, x_d, law_weights(cfg, rng),
                rng.uniform(0.0, 15.0, 6))
        a, b = compiled.step(*args), python.step(*args)
        mine, ref = compiled_step_state(compiled.core), python.step_state()
        for task in tasks:
            for part, x, y in zip("AbW", task.terms(mine), task.terms(ref), strict=True):
                name = f"{type(task).__name__} {part}"
                worst[name] = max(worst.get(name, 0.0), relative_difference(x, y))
        core = compiled.core
        for name, x, y in (("H_a", core.H_a, python.qp_a.H), ("c_a", core.c_a, python.qp_a.c),
                           ("H_b", core.H_b, python.qp_b_free.H), ("c_b", core.c_b, python.qp_b_free.c),
                           ("box", np.concatenate((core.lb_a, core.ub_a)),
                            np.concatenate(python.joint_limit.bounds(q, args[1]))),
                           ("f_ctc", a.f_ctc, b.f_ctc), ("tau", a.tau, b.tau)):
            worst[name] = max(worst[name], relative_difference(x, y))
        assert (a.status_a, a.status_b, a.fallback, a.torque_saturated, a.accel_clipped, a.speed_limited) \
            == (b.status_a, b.status_b, b.fallback, b.torque_saturated, b.accel_clipped, b.speed_limited), k
        assert np.array_equal(a.dominant, b.dominant)
    assert len(worst) == 7 + 3 * len(tasks) == 7 + 3 * 8
    assert max(worst.values()) <= TOL, worst


def test_the_compiled_step_steps_as_the_python_one_in_a_closed_loop(cfg, rng):
    """A Pinocchio plant, a target 6 cm away, an operator's push, a sensed contact that comes and
    goes, the law's weights changing every 10 steps: the same torque within 1e-9 at every step, the
    same counters, and the model the nodes read (q, the tcp pose, g) the same."""
    compiled, python = CompiledController(cfg), QPController(cfg)
    worst = 0.0
    for _, (a, b) in closed_loop(cfg, rng, (compiled, python)):
        worst = max(worst, float(np.abs(a.tau - b.tau).max()))
        assert (a.status_a, a.fallbacks, a.power_violations) == (b.status_a, b.fallbacks, b.power_violations)
    assert worst <= TOL, worst
    assert np.linalg.norm(compiled.model.p - start_pose(cfg)[0]) > 0.01  # the loop moved the tool
    np.testing.assert_allclose(compiled.model.q, python.model.q, atol=0)
    np.testing.assert_allclose(compiled.model.oMf.homogeneous, python.model.oMf.homogeneous, atol=1e-12)
    np.testing.assert_allclose(compiled.model.gravity(), python.model.gravity(), atol=1e-9)


ALLOCATION_COUNTER = r"""
#define _GNU_SOURCE
#include <stddef.h>
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void *__libc_memalign(size_t, size_t);
static long count;
static int counting;
void *malloc(size_t n) { count += counting; return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { count += counting; return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { count += counting; return __libc_realloc(p, n); }
void *memalign(size_t a, size_t n) { count += counting; return __libc_memalign(a, n); }
void *aligned_alloc(size_t a, size_t n) { count += counting; return __libc_memalign(a, n); }
int posix_memalign(void **r, size_t a, size_t n) {
    count += counting;
    *r = __libc_memalign(a, n);
    return *r ? 0 : 12;
}
void allocations_start(void) { count = 0; counting = 1; }
long allocations_stop(void) { counting = 0; return count; }
"""

ALLOCATION_PROBE = """
import ctypes, sys
import numpy as np
from services.common.config import load_config
from services.controller import cost_tasks
from services.controller.compiled import CompiledController
counter = ctypes.CDLL(sys.argv[1])
cfg = load_config()
ctl = CompiledController(cfg)
rng = np.random.default_rng(0)
n = 2000
q = np.array(cfg.robot.q_ready) + rng.uniform(-0.05, 0.05, (n, 7))
dq = rng.uniform(-0.05, 0.05, (n, 7))
tau_ext = 0.3 * rng.normal(size=(n, 7))
f_env = np.where(rng.random((n, 1)) < 0.5, 0.0, 1.0) * np.array([0.5, -0.5, -10.0, 0.0, 0.0, 0.0])
ctl.step(q[0], dq[0], tau_ext[0], f_env[0], None, np.tile([0.3, 0.3, 0.4], (6, 1)), np.full(6, 5.0))
ctl.core.run(q[:10], dq[:10], tau_ext[:10], f_env[:10])  # warm: the QPs' first solves
fallbacks = ctl.core.fallbacks
counter.allocations_start()
np.empty(1 << 20)  # the counter counts: one allocation of numpy's
probe = counter.allocations_stop()
counter.allocations_start()
ctl.core.run(q[:10], dq[:10], tau_ext[:10], f_env[:10])
few = counter.allocations_stop()
counter.allocations_start()
ctl.core.run(q, dq, tau_ext, f_env)
many = counter.allocations_stop()
piqp_solves = sum(ctl.core.piqp_solves)
print(probe, few, many, ctl.core.fallbacks - fallbacks, ctl.core.torque_projections, piqp_solves)
"""


def test_the_compiled_step_allocates_nothing_per_step(tmp_path):
    """malloc, calloc, realloc and the aligned allocators counted (a library preloaded into a fresh
    interpreter) while the compiled step runs 10 and 2000 steps in C++ (contact and free motion, the
    cone's rows half of the time, PIQP solving where the closed form does not): the 2000 steps
    allocate no more than the 10 (PIQP is set up once, at construction; its updates allocate nothing)."""
    shim = tmp_path / "count_allocations.so"
    source = tmp_path / "count_allocations.c"
    source.write_text(ALLOCATION_COUNTER)
    subprocess.run(["cc", "-shared", "-fPIC", "-O1", "-o", str(shim), str(source)], check=True, timeout=60)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(ALLOCATION_PROBE), str(shim)], cwd=ROOT,
                         env={"LD_PRELOAD": str(shim), "PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT),
                              "OPENBLAS_NUM_THREADS": "1"},
                         capture_output=True, text=True, timeout=120, check=True)
    probe, few, many, fallbacks, projections, piqp_solves = (int(v) for v in out.stdout.split()[-6:])
    assert probe >= 1  # the counter counts
    assert fallbacks == 0 and projections == 0 and piqp_solves > 100  # PIQP solved the cone's QP often
    assert many == few, out.stdout


def test_inputs_read_only_strided_or_lists_step_as_arrays(cfg):
    """What the nodes hand the step: read-only views of shared buffers, strided slices, lists,
    numpy's bools; the same result as on plain arrays."""
    q = np.array(cfg.robot.q_ready)
    plain = CompiledController(cfg).step(q, np.zeros(7), np.zeros(7), np.ones(6), (q[:3] + 0.1, np.array(
        [0.0, 0.0, 0.0, 1.0])), np.tile([0.6, 0.3, 0.1], (6, 1)), np.ones(6))
    shared = np.zeros((6, 2))
    shared[:, 0] = 1.0
    frozen = q.copy()
    frozen.setflags(write=False)
    weights = np.tile([0.6, 0.3, 0.1], (6, 1)).T.copy().T  # F-ordered
    weights.setflags(write=False)
    other = CompiledController(cfg).step(frozen, [0.0] * 7, np.zeros(7), shared[:, 0], (list(q[:3] + 0.1), (
        0.0, 0.0, 0.0, 1.0)), weights, [1.0] * 6, fresh=np.bool_(True), f_env_in_sensor=np.bool_(False))
    np.testing.assert_array_equal(plain.tau, other.tau)
