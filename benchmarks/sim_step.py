"""Simulator step cost: one sim-loop iteration = step(tau) + joint_state() + ft_wrench().

Free space: the arm at q_ready under gravity compensation (empty scene).  Peg contact: the peg pushed
to the bottom of the bore (it touches the walls and the bottom), then held there by a constant torque.
Prints the figures and, as the last line, one JSON object (us_per_step, us_per_step_peg_contact).
Targets: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from services.common.config import load_config
from services.sim.drive import TipImpedance
from services.sim.world import SimWorld


def _time_loop(world, tau, steps: int) -> tuple[float, float, int]:
    """(us per sim-loop iteration, us per bare step(), steps with tool contact)."""
    contact = 0
    t0 = time.perf_counter()
    for _ in range(steps):
        world.step(tau)
        world.joint_state()
        if world.ft_wrench().any():
            contact += 1
    loop = (time.perf_counter() - t0) / steps * 1e6
    t0 = time.perf_counter()
    for _ in range(steps):
        world.step(tau)
    bare = (time.perf_counter() - t0) / steps * 1e6
    return loop, bare, contact


def _insert_peg(world) -> np.ndarray:
    world.reset("peg_in_hole", seed=0)
    drv = TipImpedance(world)
    x0, quat0 = world.tcp_pose()
    mouth, _ = world.hole_pose()
    tau = None
    for k in range(2000):
        s = min(1.0, k / 1400)
        xd = np.array([mouth[0], mouth[1], x0[2] + s * (mouth[2] - 0.035 - x0[2])])
        tau = drv.torque(xd, quat0)
        world.step(tau)
    depth = world.truth()["insertion_depth_m"]
    if depth < 0.025:
        raise RuntimeError(f"peg did not go in (depth {depth:.4f} m)")
    return tau


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    world = SimWorld(load_config())
    free, free_bare, peg, peg_bare, frac = [], [], [], [], []
    for _ in range(args.repeats):
        world.reset("empty", seed=0)
        loop, bare, _ = _time_loop(world, world.gravity_torque(), args.steps)
        free.append(loop)
        free_bare.append(bare)
        tau = _insert_peg(world)
        loop, bare, contact = _time_loop(world, tau, args.steps)
        peg.append(loop)
        peg_bare.append(bare)
        frac.append(contact / args.steps)
    out = {
        "us_per_step": round(statistics.median(free), 2),
        "us_per_step_peg_contact": round(statistics.median(peg), 2),
        "us_per_bare_step": round(statistics.median(free_bare), 2),
        "us_per_bare_step_peg_contact": round(statistics.median(peg_bare), 2),
        "peg_contact_fraction": round(min(frac), 3),
        "repeats": args.repeats,
        "steps": args.steps,
    }
    print(f"free space    : {out['us_per_step']:8.2f} us/step with sensors "
          f"({out['us_per_bare_step']:.2f} bare step), all repeats {[round(v, 1) for v in free]}")
    print(f"peg in bore   : {out['us_per_step_peg_contact']:8.2f} us/step with sensors "
          f"({out['us_per_bare_step_peg_contact']:.2f} bare step), all repeats {[round(v, 1) for v in peg]}, "
          f"steps in contact >= {out['peg_contact_fraction']:.1%}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
