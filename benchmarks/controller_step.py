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
the wrappers add their own ~1 us per phase).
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
from services.controller.controller import QPController  # noqa: E402
from services.controller.messages import ContactPeaks, status_message, torque_message  # noqa: E402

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
    """``steps`` timed control steps (after ``warmup``) of a controller on ``cfg`` in the closed loop of
    the module docstring; returns (controller, step times, (QP 24a, QP 24b) times, message times) [us]."""
    ctl = QPController(cfg)
    ctl.phase_ns = time_phases(ctl) if phases else None
    model = ctl.model.model
    data = model.createData()
    q = np.array(cfg.robot.q_ready, dtype=float)
    dq = np.zeros(7)
    ctl.model.update(q, dq)
    p0, R0 = ctl.model.p.copy(), ctl.model.R.copy()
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
        ddq = pin.aba(model, data, q, dq, r.tau)
        q = q + dt * dq + 0.5 * dt * dt * ddq
        dq = dq + dt * ddq
    gc.enable()
    return ctl, times, parts, encode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--reference-steps", type=int, default=2000,
                    help="steps of the python backend (the task classes); 0: skip it")
    ap.add_argument("--phases", action="store_true", help="also time the fused step's phases (own run)")
    args = ap.parse_args()
    cfg = load_config()
    decimation = cfg.clock.agent_decimation
    calib = np.zeros(7)
    t_cal = time.perf_counter_ns()
    for _ in range(20000):
        np.add(calib, calib, out=calib)
    numpy_op_ns = (time.perf_counter_ns() - t_cal) / 20000
    ctl, times, parts, encode = closed_loop(cfg, args.steps, args.warmup, messages=True)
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
        _ctl, ref, _parts, _enc = closed_loop(python_cfg, args.reference_steps, args.warmup, messages=False)
        r50, r99 = np.percentile(ref, [50, 99])
        print(f"backend python (the task classes), {args.reference_steps} steps: p50 {r50:.1f} us, "
              f"p99 {r99:.1f} us ({r50 / p50:.1f}x the fused step)")
        figures.update(python_tasks_p50_us=round(float(r50), 2), python_tasks_p99_us=round(float(r99), 2))
    print(json.dumps({**figures, "numpy_op_ns": round(numpy_op_ns, 1), "steps": args.steps}))


if __name__ == "__main__":
    main()
