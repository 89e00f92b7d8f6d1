"""Configuration of training: the point-mass model (eq. 35), its scenarios and the A2C presets.

The point mass responds like one axis of the deployed controller: its gains K_p, K_v, Λ_d, C_d are
the controller's (``controller`` section); only its mass Λ is its own.  The reward weights and
the law's bounds are in the ``agents`` section (shared).
"""

from __future__ import annotations

from services.common.config import param, section


@section("training")
class TrainingConfig:
    # eq. 35 point mass: one local axis of the controller, whose gains it reads (controller section)
    mass: float = param(3.6, 0.1, 100.0,
                        doc="Λ [kg] of eq. 35 (paper: 10): the Panda's translational Cartesian mass at "
                            "robot.q_ready (services.controller.model.RobotModel), 3 / tr(J_t B^-1 J_t^T) = "
                            "3.57 kg, the harmonic mean of the masses felt along any three orthogonal axes "
                            "(tool x, y, z: 3.32, 3.24, 4.35 kg; world x, y, z: 3.74, 2.92, 4.35 kg). "
                            "The QP fixes J qdd and f per axis, so a force f along an axis accelerates it "
                            "by (J B^-1 J^T)_ii f: 1 / (J B^-1 J^T)_ii is the mass the axis responds with "
                            "(IK spring Λ K_p, AC gain Λ/Λ_d). The paper's 10 kg would make the IK spring "
                            "almost 3x too stiff and Λ/Λ_d - 1 = +1 instead of -0.28")
    # scenarios
    episode_s: float = param(10.0, 0.1, 600.0, doc="episode length [s]: 4 segments of 2.5 s")
    segments: int = param(4, 1, 100, doc="segments per episode (types: p_*)")
    p_free: float = param(0.3, 0.0, 1.0, doc="probability of a free-motion segment")
    p_contact: float = param(0.3, 0.0, 1.0, doc="probability of a contact segment")
    p_contact_operator: float = param(0.15, 0.0, 1.0,
                                      doc="probability of a contact segment in which the operator's hand "
                                          "grabs the pressing tool and pulls it off the wall (the peg "
                                          "disengaged by hand, a polishing disc lifted); the rest: "
                                          "operator segments without contact")
    free_jump: float = param(0.08, 0.0, 1.0, doc="free motion: x_d jumps by up to ± this [m]")
    free_wall: list[float] = param([0.10, 0.18], 0.0, 10.0, doc="free: wall this far beyond x_d [m]")
    retreat_jump: list[float] = param([0.06, 0.12], 0.0, 1.0,
                                      doc="free, begun pressing on the wall: x_d this far off it, the wall "
                                          "kept [m]; above 0.08 m (s_e > 0.8) eq. 30 prefers leaving "
                                          "the wall to pressing at the force bound (α1 s_e > α3)")
    contact_wall: list[float] = param([0.03, 0.10], 0.0, 10.0, doc="contact: wall ahead [m]")
    contact_depth: list[float] = param([0.0, 0.002], 0.0, 1.0,
                                       doc="contact: x_d behind the wall [m], no deeper than a geometric "
                                           "model's error (a plate or a bore known to within 2 mm), as a "
                                           "job places it: the pressing has to come from FC, since IK's "
                                           "spring over 2 mm presses at most Λ K_p × 2 mm ≈ 6.5 N (Λ K_p = "
                                           "3240 N/m). With the target 3-10 mm behind the wall IK alone "
                                           "pressed 4-23 N, and eq. 30 paid FC too little to be learned "
                                           "from the reward (the rule's FC part scored below always-IK)")
    wall_k: list[float] = param([2000.0, 8000.0], 1.0, 1e6, doc="wall stiffness [N/m]")
    wall_c: float = param(150.0, 0.0, 1e4,
                          doc="wall damping while penetrated [N s/m]: ζ ≈ 0.56 at 5000 N/m on Λ = 3.6 kg")
    hand_d: list[float] = param([0.03, 0.08], 0.0, 1.0, doc="operator pulls this far [m]")
    hand_hold: list[float] = param([1.0, 1.8], 0.0, 100.0, doc="operator holds for [s], then releases")
    hand_k: list[float] = param([1500.0, 3000.0], 1.0, 1e6, doc="hand grip stiffness [N/m]: a firm grip")
    hand_c: float = param(30.0, 0.0, 1e4, doc="hand grip damping [N s/m]")
    hand_ramp_s: float = param(0.3, 0.001, 10.0, doc="the hand reaches its pull distance in [s]")
    grab_s: list[float] = param([0.8, 1.2], 0.0, 100.0,
                                doc="contact+operator: the hand grabs the pressing tool this long into "
                                    "the segment [s] (the tool has reached the wall by then)")
    grab_hold: list[float] = param([0.8, 1.2], 0.0, 100.0,
                                   doc="contact+operator: the hand pulls off the wall for [s], then "
                                       "releases (x_d := the taught position); ends within the segment")
    p_pressing_axis: float = param(0.5, 0.0, 1.0,
                                   doc="probability that an episode's axis is one FC presses along "
                                       "(controller.fd_default_sign nonzero: the tool axis); the others "
                                       "are one of the axes where FC holds zero force, undamped "
                                       "(controller.fc_press_walls False; with it True, FC presses there "
                                       "once a contact over controller.contact_force was sensed). The six "
                                       "agents share one policy and five of their axes are of the second "
                                       "kind: a point mass that pressed along every axis taught a policy "
                                       "to take FC near its target with nothing sensed, which on those "
                                       "axes lets the tool float (on peg-in-hole trial 0 the peg's tilt "
                                       "stayed at 3-4 deg while it pressed, and its insertions took 8.8 s, "
                                       "not 5.1 s)")
    random_init: bool = param(True, doc="random initial w̆ and f_d: exploration of the law's state")
    heldout_seed: int = param(1_000_000_000, 0, 2**62, doc="held-out evaluation scenario seeds start here")
    heldout_n: int = param(64, 1, 100000, doc="held-out evaluation scenarios")
