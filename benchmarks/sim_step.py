"""Simulator step cost: one sim-loop iteration = what the sim node computes per step.

Three worlds, each held still by a constant torque:

* free space: the ``empty`` scene, the arm at ``q_ready`` under gravity compensation (the robot alone:
  the world makes no contact query there);
* free space in the peg scene: the same arm above the block of the ``peg_in_hole`` scene (touching
  nothing, but the contact query runs every step);
* peg contact: the ``peg_in_hole`` scene of seed 0 with its clamping error (the block where the
  simulator drew it: 0.8 mm off its nominal pose, tilted by 4 deg): the tip impedance aligns the peg
  with the true bore axis (``world.hole_pose()``, ``truth()["hole_axis"]``), pushes it 5 mm beyond the
  bottom of the bore and its last torque then holds it there, touching the bottom and the walls.

Each round times, on the same world and with the same torque, ``--steps`` iterations of

* the sim loop, as :meth:`services.sim.node.SimNode.publish_state` reads the world: ``world.step(tau)``
  and ``world.readings()`` (joint state, ``tau_ext`` and the F/T reading) every step, ``world.truth()``
  every ``clock.truth_decimation`` steps (the node's ``truth/<scene>`` rate; the ``empty`` scene has
  none) and the scene's poses every ``clock.scene_decimation`` steps (publication itself, over the
  bus, is ``bus_rtt.py``'s);
* the bare step: ``world.step(tau)`` alone (torque clamp, joint friction, one joint-state read,
  ``stepSimulation``): the ratio loop / bare is the cost of the sensing;
* PyBullet's own step: ``setJointMotorControlArray`` + ``stepSimulation`` with that torque, the least
  any torque-driven PyBullet loop does (``..._vs_pybullet``: what the whole loop adds to it).

Rounds go through the worlds in turn and rotate the order of the three loops, so that the machine's
load falls on all of them alike; the figures are the medians over the rounds and each ratio is the
median of the ratios within a round.  Prints the figures and, as its last line, one JSON object
(``us_per_step``, ``us_per_bare_step``, ``ratio_free``; the same ``..._peg_contact``, ``ratio_peg_contact``
and ``..._free_in_scene``).  Targets: docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import pybullet as p

from services.common.config import load_config
from services.sim.drive import TipImpedance
from services.sim.world import ARM_JOINTS, SimWorld

PUSH_BELOW_BOTTOM = 0.005   # [m] the impedance target lies this far beyond the bottom of the bore


def _insert_peg(world) -> np.ndarray:
    """Peg to the bottom of the true bore (seed 0's clamping error); returns the torque that holds it."""
    world.reset("peg_in_hole", seed=0)
    drv = TipImpedance(world)
    x0, quat0 = world.tcp_pose()
    _, hole_quat = world.hole_pose()
    hole = world.truth()
    mouth, axis = hole["hole_mouth"], hole["hole_axis"]     # the axis points out of the bore
    _, quat_d = p.multiplyTransforms((0, 0, 0), hole_quat, (0, 0, 0), quat0)   # peg along -axis
    bore = world.scfg.peg.hole_depth
    start, end = float((x0 - mouth) @ axis), -(bore + PUSH_BELOW_BOTTOM)
    tau = None
    for k in range(2000):
        s = min(1.0, k / 1400)
        tau = drv.torque(mouth + ((1 - s) * start + s * end) * axis, quat_d)
        world.step(tau)
    depth = world.truth()["insertion_depth_m"]
    if depth < bore - 0.005:
        raise RuntimeError(f"peg did not go in (depth {depth:.4f} m)")
    return tau


def _loop(world, tau, steps: int) -> None:
    clock = world.cfg.clock
    truth = world.scene_name != "empty"
    for _ in range(steps):
        world.step(tau)
        world.readings()
        k = world.step_count
        if truth and k % clock.truth_decimation == 0:
            world.truth()
        if k % clock.scene_decimation == 0:
            world.scene_poses()


def _bare(world, tau, steps: int) -> None:
    for _ in range(steps):
        world.step(tau)


def _pybullet(world, tau, steps: int) -> None:
    cid, robot = world.cid, world.robot
    forces = np.clip(tau, -world.tau_max, world.tau_max).tolist()
    for _ in range(steps):
        p.setJointMotorControlArray(robot, ARM_JOINTS, p.TORQUE_CONTROL, forces=forces, physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
    world.step_count += steps               # the world's per-step caches know the state moved on


LOOPS = {"loop": _loop, "bare": _bare, "pybullet": _pybullet}


def _round(world, tau, steps: int, order: int) -> tuple[dict, bool]:
    """us per iteration of each loop, in a rotated order; whether the tool touched at the end of the
    sim loop (checked outside the timing)."""
    us, touching = {}, False
    names = list(LOOPS)
    for i in range(len(names)):
        name = names[(i + order) % len(names)]
        t0 = time.perf_counter()
        LOOPS[name](world, tau, steps)
        us[name] = (time.perf_counter() - t0) / steps * 1e6
        if name == "loop":
            touching = bool(world.ft_wrench().any())
    return us, touching


def _figures(rows: list[dict], suffix: str, ratio: str) -> dict:
    """Medians over the rounds: us per iteration of each loop, and the ratios within a round."""
    def med(values):
        return statistics.median(values)
    return {
        f"us_per_step{suffix}": round(med(r["loop"] for r in rows), 2),
        f"us_per_bare_step{suffix}": round(med(r["bare"] for r in rows), 2),
        f"us_per_pybullet_step{suffix}": round(med(r["pybullet"] for r in rows), 2),
        f"ratio_{ratio}": round(med(r["loop"] / r["bare"] for r in rows), 3),
        f"ratio_{ratio}_vs_pybullet": round(med(r["loop"] / r["pybullet"] for r in rows), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=300, help="iterations of each loop per round")
    parser.add_argument("--rounds", type=int, default=30)
    args = parser.parse_args()
    cfg = load_config()
    cases = []                              # (label, JSON key suffix, ratio name, world, torque)
    for label, suffix, ratio, scene in (("free space", "", "free", "empty"),
                                        ("free, peg scene", "_free_in_scene", "free_in_scene",
                                         "peg_in_hole")):
        world = SimWorld(cfg)
        world.reset(scene, seed=0)
        cases.append((label, suffix, ratio, world, world.gravity_torque()))
    peg_world = SimWorld(cfg)
    cases.append(("peg in bore", "_peg_contact", "peg_contact", peg_world, _insert_peg(peg_world)))
    rows = {label: [] for label, *_ in cases}
    touching = []
    for k in range(args.rounds):
        for label, _, _, world, tau in cases:
            us, touch = _round(world, tau, args.steps, k)
            rows[label].append(us)
            if world is peg_world:
                touching.append(touch)
    depth = peg_world.truth()["insertion_depth_m"]
    out = {}
    for label, suffix, ratio, world, _ in cases:
        out.update(_figures(rows[label], suffix, ratio))
        vs_pybullet = out[f"ratio_{ratio}_vs_pybullet"]
        print(f"{label:15s}: {out['us_per_step' + suffix]:7.2f} us/step with sensors, "
              f"{out['us_per_bare_step' + suffix]:.2f} bare step (x{out['ratio_' + ratio]:.3f}), "
              f"{out['us_per_pybullet_step' + suffix]:.2f} PyBullet step (x{vs_pybullet:.3f}); "
              f"loop per round {[round(r['loop'], 1) for r in rows[label]]}")
        world.close()
    out.update({"peg_contact_fraction": round(sum(touching) / len(touching), 3),
                "peg_depth_m": round(depth, 4), "rounds": args.rounds, "steps": args.steps})
    print(f"peg in bore    : the F/T reads a contact at the end of {sum(touching)} of {len(touching)} "
          f"rounds, depth {depth * 1000:.1f} mm at the end")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
