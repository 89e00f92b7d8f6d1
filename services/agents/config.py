"""Configuration of the adaptation agents: the parameters of the adaptation law (eq. 26-30).

The paper's Table II (state limits) and Table III (reward weights) are images lost from its text;
the values below are our choices, each justified in its ``doc``.  The training environment reads
the same section, so that what is trained is what runs.
"""

from __future__ import annotations

from services.common.config import param, section

AXES = ("x", "y", "z", "rx", "ry", "rz")


@section("agents")
class AgentsConfig:
    # eq. 26 normalization bounds (Table II lost), translational axes
    e_max: float = param(0.10, 1e-4, 10.0, doc="ē_x [m]: a 10 cm error is 'large' for a Panda job")
    f_env_max: float = param(20.0, 0.1, 200.0, doc="f̄_env [N]: the QP's force limit (±20 N, paper)")
    f_ope_max: float = param(20.0, 0.1, 200.0, doc="f̄_ope [N]: same scale as the wrench limit")
    fd_max: float = param(20.0, 0.0, 200.0, doc="f̄_d [N] of eq. 21: no more than the wrench limit")
    # rotational axes: their own bounds in rad and N m
    e_max_rot: float = param(0.35, 1e-4, 3.2, doc="ē_x rot [rad]: 20 deg is a large tilt for the peg")
    f_env_max_rot: float = param(5.0, 0.01, 50.0, doc="f̄_env rot [N m]: the QP's torque limit (±5 N m)")
    f_ope_max_rot: float = param(5.0, 0.01, 50.0, doc="f̄_ope rot [N m]: same as the torque limit")
    fd_max_rot: float = param(5.0, 0.0, 50.0, doc="f̄_d rot [N m]: no more than the torque limit")
    # eq. 29 integration
    sigma_w: float = param(6.0, 0.1, 100.0, doc="σ_w (paper: 6): full swing of w̆ (σ_w) in 1 s")
    sigma_f: float = param(10.0, 0.0, 1000.0, doc="σ_f [N/s] (paper: 10): 0 to f̄_d=20 N in 2 s")
    sigma_f_rot: float = param(2.5, 0.0, 1000.0,
                               doc="σ_f rot [N m/s]: scaled as f̄_d rot / f̄_d so the sweep also takes 2 s")
    w_breve0: list[float] = param([3.0, -3.0, -3.0], -50.0, 50.0,
                                  doc="initial w̆ (IK dominant, w1 = 0.995): the robot starts stiff")
    fd0: float = param(0.0, 0.0, 200.0, doc="initial f_d: no pressing before any contact")
    # eq. 30 reward weights (Table III lost)
    alpha: list[float] = param([2.5, 3.0, 2.0, 0.1], 0.0, 100.0,
                               doc="α1..α4: operator comfort > tracking > contact > f_d economy; "
                                   "α1 > α3 + α4 so that pressing a wall in free motion never pays "
                                   "(no 'always force' hacking), α2 > α1 so that yielding to the hand "
                                   "pays more than holding x_d (see training/policies/README.md)")
    policy: str = param("training/policies/search_axis.npz",
                        doc="policy the agents load (relative to the repository root): the mode policy "
                            "searched from the reward alone (training/policies/README.md), or a trainer's "
                            "actor: the runtime export (.npz, read without torch) of its .pt, or the .pt "
                            "(imports torch)")
    train_policy: str = param("training/policies/a2c_from_search_axis.pt",
                              doc="the actor that `a3cqp agent --mode train` samples and fine-tunes on the "
                                  "full system (a trainer's .pt on its preset's features: a mode policy has "
                                  "no distribution to sample): A2C from the imitation of the searched "
                                  "policy, reward-only like it")
    stale_after_ticks: int = param(3, 1, 1000, doc="an observation older than this is stale: hold")
    # The fixed hand-tuned blend baseline (`a3cqp agent --mode blend`), per local axis x..rz
    blend_weights: list[float] = param([0.8, 0.2, 0.0, 0.8, 0.2, 0.0, 0.5, 0.2, 0.3,
                                        0.8, 0.2, 0.0, 0.8, 0.2, 0.0, 0.8, 0.2, 0.0], 0.0, 1.0,
                                       doc="(w1, w2, w3) per axis: stiff x-y guidance, a compliant z that "
                                           "presses (w3 = 0.3), some admittance everywhere for the operator")
    blend_fd: list[float] = param([0.0, 0.0, 8.0, 0.0, 0.0, 0.0], 0.0, 200.0,
                                  doc="f_d per axis of the blend baseline [N, N m]: 8 N down along z")
