"""Configuration of the simulator (section ``sim`` of ``a3cqp.yaml``).

World frame W: the robot base, z up.  Lengths in metres, angles in degrees unless named ``_rad``.
"""

from __future__ import annotations

import dataclasses

from services.common.config import param, section


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    solver_iterations: int = param(10, 5, 500,
                                   doc="Bullet solver iterations (default 50): with ~10 contact points in "
                                       "the bore, 10 gives the same insertions, jams and F/T readings as 20 "
                                       "(the tests pass) and saves ~5-10 % of a contact step")
    contact_threshold: float = param(2e-4, 1e-5, 0.02,
                                     doc="tool contacts farther than this [m] are not solved (Bullet's "
                                         "0.02 solves every wall of the 0.25 mm-clearance bore every step)")
    contact_breaking_threshold: float = param(
        1e-3, 1e-4, 0.1,
        doc="Bullet's contactBreakingThreshold [m] (default 0.02), PROCESS-WIDE in Bullet: every SimWorld "
            "sets it at reset.  Bullet scales it per pair by the smaller shape's bounding radius (~22 mm "
            "for a wall box), so 1e-3 keeps points within ~20 um and 0.02 within ~0.4 mm: with the peg in "
            "the 0.25 mm-clearance bore that was ~50 points on all 16 walls, ~40 of them solved, every "
            "step (2-3x the step cost); it also widens every AABB by itself (broadphase pairs)")
    joint_damping: float = param(0.05, 0.0, 5.0,
                                 doc="viscous joint friction [N m s/rad], a small physical loss "
                                     "(not in the torque limit); the controller does not model it")
    brake_damping: float = param(10.0, 0.0, 100.0,
                                 doc="damping [N m s/rad] of brake_torque(): time constant I/d ~0.2 s on "
                                     "the shoulder (~2 kg m^2 here: the URDF's link inertias are 0.1), "
                                     "explicit-Euler stable (d dt / I = 0.1 on the 0.1 kg m^2 wrist)")
    friction: float = param(0.5, 0.0, 2.0,
                            doc="Coulomb friction of the tool against the hole block (steel ~0.5; "
                                "the stall rule K e_xy < mu F of docs/simulation.md uses 0.5)")
    tool_sides: int = param(32, 8, 128, doc="sides of the convex-hull prism of the tool (docs/simulation.md)")


@dataclasses.dataclass(frozen=True)
class PegHoleConfig:
    hole_diameter: float = param(0.0205, 0.005, 0.06, doc="bore Ø [m] (paper: 20.5 mm)")
    hole_depth: float = param(0.030, 0.025, 0.1, doc="bore depth [m] (issue: at least 25 mm)")
    ring_boxes: int = param(16, 8, 64, doc="static boxes of the bore wall (docs/simulation.md: N = 16 works; "
                                           "one compound keeps only 16 children)")
    ring_thickness: float = param(0.030, 0.005, 0.1, doc="radial thickness of the ring boxes [m]")
    plate_thickness: float = param(0.010, 0.002, 0.05, doc="base plate under the ring [m]")
    plate_size: float = param(0.10, 0.05, 0.3, doc="side of the square base plate [m]")
    mouth_height: float = param(0.34, 0.05, 0.8,
                                doc="nominal bore mouth height in W [m]: the block sits on a vise "
                                    "(a riser box) on the table, 117 mm below the peg tip at q_ready")
    hole_xy: list[float] = param([0.307, 0.0], -1.0, 1.0,
                                 doc="nominal bore axis in W [m]: right below the tool tip at q_ready")
    position_error: float = param(0.001, 0.0, 0.05,
                                  doc="the block is clamped up to this far from its nominal position in "
                                      "x-y [m] (seeded, uniform in the disc). The job knows only the nominal "
                                      "pose; beyond about 1 mm a job that goes to its belief leaves the "
                                      "chamferless peg on the rim (clearance 0.25 mm): in process, 0.5 and "
                                      "1 mm went in, 2 mm did not")
    tilt_deg: float = param(3.66, 0.0, 10.0,
                            doc="mean tilt of the bore axis [deg] (seeded: |N(tilt_deg, tilt_sd_deg)| about "
                                "a random horizontal axis through the mouth), which the job does not know: "
                                "the peg touches down as tilted as Table VI's 3.66 +- 0.45 deg")
    tilt_sd_deg: float = param(0.45, 0.0, 5.0, doc="standard deviation of that tilt [deg]")


@dataclasses.dataclass(frozen=True)
class PolishConfig:
    plate_size: list[float] = param([0.30, 0.30, 0.020], 0.005, 1.0, doc="wooden plate x, y, thickness [m]")
    plate_xy: list[float] = param([0.35, 0.0], -1.0, 1.0, doc="plate centre in W [m], in front of the robot")
    top_height: float = param(0.30, 0.05, 0.8,
                              doc="plate top in W [m] (on a support block on the table): 197 mm below "
                                  "the disc at q_ready")
    friction: float = param(0.4, 0.0, 2.0, doc="abrasive disc on wood")


@section("sim")
class SimConfig:
    table_height: float = param(0.0, -0.5, 0.5,
                                doc="worktable top in W [m]: the robot base stands on it (base links "
                                    "do not collide with it)")
    table_size: list[float] = param([0.8, 1.0], 0.1, 3.0,
                                    doc="table x, y [m], centred 0.25 m in front of the base")
    settle_steps: int = param(0, 0, 5000, doc="steps with brake torque run by reset() (0: start at rest)")
    operator_max_force: float = param(150.0, 1.0, 1000.0,
                                      doc="an operator/wrench with a force above this [N] is refused "
                                          "(counted): ISO/TS 15066's transient limit for a hand is 140 N; "
                                          "the scenarios push up to 30 N, the dashboard 40 N")
    operator_max_torque: float = param(15.0, 0.1, 100.0,
                                       doc="an operator/wrench with a moment above this [N m] is refused")
    reset_max_offset: float = param(0.05, 0.0, 0.5,
                                    doc="a sim/control reset moving the hole more than this [m] along any "
                                        "axis is refused (the seeded draws stay within peg.position_error)")
    reset_max_tilt_deg: float = param(10.0, 0.0, 45.0, doc="... or tilting it more than this [deg]")
    physics: PhysicsConfig = param(None, doc="contact and joint physics")
    peg: PegHoleConfig = param(None, doc="peg-in-hole scene")
    polish: PolishConfig = param(None, doc="polishing scene")
