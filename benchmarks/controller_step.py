"""One control step of the QP controller in process: model update + QP 24a + QP 24b + torque law.

The robot state follows a closed loop on a Pinocchio plant (pin.aba) toward targets that change every
0.5 s, with the agents' weights drifting through mixed blends, so the QPs see realistic warm starts.
``QPController.step`` is timed (``p50_us``, ``p99_us``), and separately the messages the controller node
makes of its result, built and encoded as in node.py (``cmd/torque`` every step, ``controller/status``
every 10th: ``encode_p50_us``, ``encode_mean_us``; step + encode: ``with_encode_p50_us``,
``with_encode_p99_us``); the plant is not. The same loop on ``controller.backend: python`` (QP 24
assembled from the task classes of cost_tasks.py, the readable reference) gives ``python_tasks_p50_us``
and ``python_tasks_p99_us`` (``--reference-steps``, 0: skipped). ``--phases`` also prints where the
fused step's time goes, each phase of ``QPController.step`` timed (wrapped in this benchmark only;
the wrappers add their own ~1 us per phase). The same loop on ``controller.backend: compiled`` (the
step in C++, services/controller/compiled.py), called from Python as the nodes call it and returning
the same StepResult, gives ``compiled_p50_us`` and ``compiled_p99_us`` (``--compiled-steps``), its
ratios to the Python step's two QP solves and to its own p50 (``compiled_p50_over_qps``, goal
<= 2.5; ``compiled_p99_over_p50``, goal <= 2), and ``compiled_core_p50_us``, ``compiled_core_p99_us``,
the same steps timed inside C++ (the step without its Python call and its StepResult). What the
machine adds to any step of that size: ``compiled_same_state_p50_us`` / ``_p99_us``, the very same
state stepped ``--same-state-steps`` times inside C++ (the same work every time).
Prints the figures; the LAST line is one JSON object (docs/benchmarks.md; target p99 <= 150 us, p50 <= 80 us).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # 6x7 products: threads only add wake-up latency

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.common.config import load_config  # noqa: E402
from services.controller.controller import make_controller  # noqa: E402
from services.controller.messages import ContactPeaks, status_message, torque_message  # noqa: E402
from services.controller.model import RobotModel, build_model  # noqa: E402

PHASES = (("model", "update", "model update (Pinocchio)"), ("", "_weights", "weights, blend"),
          ("", "_vectors", "eq. 10 error, f_ext, rotation to L"), ("stack", "assemble_a", "QP 24a terms"),
          ("qp_a", "solve", "QP 24a solve"), ("", "_solve_a", "QP 24a (terms, limits, solve)"),
          ("stack", "assemble_b", "QP 24b terms and FC"), ("qp_b_free", "solve", "QP 24b solve"),
          ("", "_solve_b", "QP 24b (terms, limits, solve)"), ("torque_law", "torque", "torque law eq. 4-7"),
          ("", "_result", "the step's result"))


def time_phases(ctl) -> dict[str, list[int]]:
    """Wrap the phases of ``ctl.step`` (:data:`PHASES`) with timers; returns their lists of ns."""
    times: dict[str, list[int]] = {}
    for owner, name, label in PHASES:
        obj = getattr(ctl, owner) if owner else ctl
        inner, samples = getattr(obj, name), times.setdefault(label, [])

        def timed(*args, _inner=inner, _samples=samples, **kw):
            t0 = time.perf_counter_ns()
            out = _inner(*args, **kw)
            _samples.append(time.perf_counter_ns() - t0)
            return out
        setattr(obj, name, timed)
    return times


def closed_loop(cfg, steps: int, warmup: int, messages: bool, phases: bool = False):
    """``steps`` timed control steps (after ``warmup``) of the controller ``cfg`` names in the closed
    loop of the module docstring; returns (controller, step times, (QP 24a, QP 24b) times, message
    times) [us], and, on the compiled backend, each step's own time inside C++ [us]."""
    ctl = make_controller(cfg)
    ctl.phase_ns = time_phases(ctl) if phases else None
    model = build_model(cfg.robot)
    data = model.createData()
    q = np.array(cfg.robot.q_ready, dtype=float)
    dq = np.zeros(7)
    start = RobotModel(cfg.robot, cfg.controller.lambda_damping)
    start.update(q, dq)
    p0, R0 = start.p.copy(), start.R.copy()
    core_times = np.zeros(steps)
    core = getattr(ctl, "core", None)  # the compiled step
    rng = np.random.default_rng(0)
    dt = cfg.clock.dt
    times = np.empty(steps)
    parts = np.empty((steps, 2))
    encode = np.zeros(steps)
    x_d = None
    w = np.tile([1.0, 0.0, 0.0], (6, 1))
    fd = np.zeros(6)
    zeros6, zeros7 = np.zeros(6), np.zeros(7)
    decimation = cfg.clock.agent_decimation
    peaks = ContactPeaks(decimation)
    # a 1 kHz process freezes the heap and keeps the cyclic GC out of the loop (no cycles are made per step)
    gc.collect()
    gc.freeze()
    gc.disable()
    for k in range(steps + warmup):
        if k % 500 == 0:
            p = p0 + rng.uniform(-0.15, 0.15, 3)
            R = pin.exp3(rng.uniform(-0.3, 0.3, 3)) @ R0
            x_d = (p, pin.Quaternion(R).coeffs().copy())
            w = rng.dirichlet([6.0, 1.0, 1.0], size=6)
            fd = rng.uniform(0.0, 3.0, 6)
        t0 = time.perf_counter_ns()
        r = ctl.step(q, dq, zeros7, zeros6, x_d, w, fd)
        t1 = time.perf_counter_ns()
        if messages:
            torque_message(k, k * dt, r).SerializeToString()
            peaks.add(r.f_env_L)
            if k % decimation == 0:  # as the node: controller/status with each observation
                status_message(k, k * dt, r, ctl.model, "approach", 1, x_d, peaks.take()).SerializeToString()
        t2 = time.perf_counter_ns()
        if k >= warmup:
            times[k - warmup] = (t1 - t0) * 1e-3
            encode[k - warmup] = (t2 - t1) * 1e-3
            parts[k - warmup] = (r.solve_us_a, r.solve_us_b)
            if core is not None:
                core_times[k - warmup] = core.step_us
        ddq = pin.aba(model, data, q, dq, r.tau)
        q = q + dt * dq + 0.5 * dt * dt * ddq
        dq = dq + dt * ddq
    gc.enable()
    return ctl, times, parts, encode, core_times


def same_state_times(cfg, steps: int) -> np.ndarray:
    """The compiled step at the ready pose, the same inputs ``steps`` times, each timed inside C++ [us]."""
    ctl = make_controller(cfg)
    q = np.array(cfg.robot.q_ready)[None]
    zeros7, zeros6 = np.zeros((1, 7)), np.zeros((1, 6))
    ctl.step(q[0], zeros7[0], zeros7[0], zeros6[0], None, np.tile([0.6, 0.3, 0.1], (6, 1)), np.ones(6))
    times = np.empty(steps)
    for k in range(steps):
        ctl.core.run(q, zeros7, zeros7, zeros6)
        times[k] = ctl.core.step_us
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--reference-steps", type=int, default=2000,
                    help="steps of the python backend (the task classes); 0: skip it")
    ap.add_argument("--compiled-steps", type=int, default=12000,
                    help="steps of the compiled backend; 0: skip it")
    ap.add_argument("--same-state-steps", type=int, default=19000,
                    help="steps of the compiled backend on one and the same state (the machine's jitter)")
    ap.add_argument("--phases", action="store_true", help="also time the fused step's phases (own run)")
    args = ap.parse_args()
    cfg = load_config(overrides={"controller": {"backend": "fused"}})  # the Python step, the reference
    decimation = cfg.clock.agent_decimation
    calib = np.zeros(7)
    t_cal = time.perf_counter_ns()
    for _ in range(20000):
        np.add(calib, calib, out=calib)
    numpy_op_ns = (time.perf_counter_ns() - t_cal) / 20000
    ctl, times, parts, encode, _ = closed_loop(cfg, args.steps, args.warmup, messages=True)
    p50, p99 = np.percentile(times, [50, 99])
    qa50, qb50 = np.median(parts, axis=0)
    both50, both99 = np.percentile(times + encode, [50, 99])
    print(f"steps {args.steps}: step p50 {p50:.1f} us, p90 {np.percentile(times, 90):.1f} us, "
          f"p99 {p99:.1f} us, max {times.max():.1f} us")
    print(f"QP 24a p50 {qa50:.1f} us, QP 24b p50 {qb50:.1f} us, fallbacks {ctl.fallbacks}, "
          f"torque projections {ctl.torque_law.torque_projections}; "
          f"machine: one small numpy op = {numpy_op_ns:.0f} ns, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"node messages (cmd/torque; controller/status every {decimation}th step; built + encoded) "
          f"p50 {np.median(encode):.1f} us, mean {encode.mean():.1f} us; "
          f"step + messages p50 {both50:.1f} us, p99 {both99:.1f} us")
    figures = {"p50_us": round(float(p50), 2), "p99_us": round(float(p99), 2),
               "qp_a_p50_us": round(float(qa50), 2), "qp_b_p50_us": round(float(qb50), 2),
               "encode_p50_us": round(float(np.median(encode)), 2),
               "encode_mean_us": round(float(encode.mean()), 2),
               "with_encode_p50_us": round(float(both50), 2),
               "with_encode_p99_us": round(float(both99), 2)}
    if args.phases:
        timed, timed_steps, *_ = closed_loop(cfg, min(args.steps, 4000), args.warmup, messages=False,
                                             phases=True)
        step50 = float(np.median(timed_steps))
        print(f"where the fused step's time goes (p50 per phase; a run of its own with timers, its step "
              f"p50 {step50:.1f} us):")
        for label, ns in timed.phase_ns.items():
            us = np.median(np.asarray(ns[args.warmup:])) * 1e-3
            print(f"  {label:34s} {us:7.1f} us  {us / step50:6.1%}")
    if args.reference_steps > 0:
        python_cfg = load_config(overrides={"controller": {"backend": "python"}})
        _ctl, ref, *_ = closed_loop(python_cfg, args.reference_steps, args.warmup, messages=False)
        r50, r99 = np.percentile(ref, [50, 99])
        print(f"backend python (the task classes), {args.reference_steps} steps: p50 {r50:.1f} us, "
              f"p99 {r99:.1f} us ({r50 / p50:.1f}x the fused step)")
        figures.update(python_tasks_p50_us=round(float(r50), 2), python_tasks_p99_us=round(float(r99), 2))
    if args.compiled_steps > 0:
        compiled_cfg = load_config(overrides={"controller": {"backend": "compiled"}})
        cctl, ctimes, cparts, _enc, core_times = closed_loop(compiled_cfg, args.compiled_steps, args.warmup,
                                                             messages=False)
        c50, c99 = np.percentile(ctimes, [50, 99])
        ca50, cb50 = np.median(cparts, axis=0)
        core50, core99 = np.percentile(core_times, [50, 99])
        over_qps, over_p50 = c50 / (qa50 + qb50), c99 / c50
        print(f"backend compiled (the step in C++, called from Python), {args.compiled_steps} steps: "
              f"p50 {c50:.1f} us, p99 {c99:.1f} us, max {ctimes.max():.1f} us, fallbacks {cctl.fallbacks}; "
              f"its QP 24a p50 {ca50:.1f} us, QP 24b p50 {cb50:.1f} us; inside C++ p50 {core50:.1f} us, "
              f"p99 {core99:.1f} us; p50 / (the Python QPs' p50) = {over_qps:.2f} (goal <= 2.5), "
              f"p99 / p50 = {over_p50:.2f} (goal <= 2); {p50 / c50:.1f}x faster than the Python step")
        same = same_state_times(compiled_cfg, args.same_state_steps)
        s50, s90, s99 = np.percentile(same, [50, 90, 99])
        print(f"the same state {args.same_state_steps} times inside C++: p50 {s50:.1f} us, p90 {s90:.1f} us, "
              f"p99 {s99:.1f} us ({s99 / s50:.2f}x p50): the machine's jitter on a step of that size")
        figures.update(compiled_p50_us=round(float(c50), 2), compiled_p99_us=round(float(c99), 2),
                       compiled_same_state_p50_us=round(float(s50), 2),
                       compiled_same_state_p99_us=round(float(s99), 2),
                       compiled_core_p50_us=round(float(core50), 2),
                       compiled_core_p99_us=round(float(core99), 2),
                       compiled_p50_over_qps=round(float(over_qps), 3),
                       compiled_p99_over_p50=round(float(over_p50), 3))
    print(json.dumps({**figures, "numpy_op_ns": round(numpy_op_ns, 1), "steps": args.steps}))


if __name__ == "__main__":
    main()
