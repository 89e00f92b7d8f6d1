"""Configuration of training: the point-mass model (eq. 35), its scenarios and the A2C presets.

Table I (QP gains) is lost from the paper's text; the point-mass gains are our choices, each
justified.  The reward weights and the law's bounds are in the ``agents`` section (shared).
"""

from __future__ import annotations

from services.common.config import param, section


@section("training")
class TrainingConfig:
    # eq. 35 point mass
    mass: float = param(10.0, 0.1, 100.0, doc="Λ [kg] of eq. 35 (paper: 10)")
    kp: float = param(200.0, 1.0, 5000.0, doc="K_p [1/s²]: Λ K_p = 2000 N/m, a stiff Panda impedance")
    kv: float = param(28.28, 0.0, 500.0, doc="K_v [1/s]: 2 √K_p, critically damped IK (eq. 10-11)")
    lambda_d: float = param(2.0, 0.01, 100.0, doc="Λ_d [kg]: light virtual mass, hand guidance is easy")
    c_d: float = param(40.0, 0.0, 1000.0, doc="C_d [N s/m]: firm but light virtual damping")
    # scenarios (DESIGN section 7 probe notes)
    episode_s: float = param(10.0, 0.1, 600.0, doc="episode length [s]: 4 segments of 2.5 s")
    segments: int = param(4, 1, 100, doc="segments per episode, each free / contact / operator")
    p_free: float = param(1 / 3, 0.0, 1.0, doc="probability of a free-motion segment")
    p_contact: float = param(1 / 3, 0.0, 1.0, doc="probability of a contact segment (rest: operator)")
    free_jump: float = param(0.08, 0.0, 1.0, doc="free motion: x_d jumps by up to ± this [m]")
    free_wall: list[float] = param([0.10, 0.18], 0.0, 10.0, doc="free: wall this far beyond x_d [m]")
    contact_wall: list[float] = param([0.03, 0.10], 0.0, 10.0, doc="contact: wall ahead [m]")
    contact_depth: list[float] = param([0.003, 0.010], 0.0, 1.0, doc="contact: x_d behind the wall [m]")
    wall_k: list[float] = param([2000.0, 8000.0], 1.0, 1e6, doc="wall stiffness [N/m]")
    wall_c: float = param(150.0, 0.0, 1e4, doc="wall damping while penetrated [N s/m]: ζ ≈ 0.3 at 5000 N/m")
    hand_d: list[float] = param([0.03, 0.08], 0.0, 1.0, doc="operator pulls this far [m]")
    hand_hold: list[float] = param([1.0, 1.8], 0.0, 100.0, doc="operator holds for [s], then releases")
    hand_k: list[float] = param([1500.0, 3000.0], 1.0, 1e6, doc="hand grip stiffness [N/m]: a firm grip")
    hand_c: float = param(30.0, 0.0, 1e4, doc="hand grip damping [N s/m]")
    hand_ramp_s: float = param(0.3, 0.001, 10.0, doc="the hand reaches its pull distance in [s]")
    random_init: bool = param(True, doc="random initial w̆ and f_d: exploration of the law's state")
    heldout_seed: int = param(1_000_000_000, 0, 2**62, doc="held-out evaluation scenario seeds start here")
    heldout_n: int = param(64, 1, 100000, doc="held-out evaluation scenarios")
