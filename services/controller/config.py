"""Parameters of the QP controller (paper section III; its Tables I-III are lost, so each value is
chosen and justified here, in the ``doc`` of its field).

Axis order everywhere: local (L) axes ``x y z rx ry rz``; weights per axis ``(w1 IK, w2 AC, w3 FC)``.
"""

from __future__ import annotations

from services.common.config import param, section

TASK_LIST_LENGTHS = tuple(range(1, 17))   # a QP names 1 to 16 tasks
# the tasks of QP 24a and 24b that the fused backend sums (stacked_tasks.py), in its order
FUSED_TASKS = (("ik", "joint_posture", "idle_axis_acceleration", "posture", "tikhonov"),
               ("admittance", "contact_force", "idle_axis_wrench"))


@section("controller")
class ControllerConfig:
    # --- IK task, eq. 10-11 -------------------------------------------------------------------
    kp: float = param(900.0, 1.0, 2500.0,
                      doc="IK translational stiffness k_p [1/s^2]: omega_n = 30 rad/s, 2 % settling "
                          "~0.19 s. Stiff enough that the x-y guidance drags the peg over the rim "
                          "against friction: Lambda k_p e > mu f_d (Lambda ~3 kg, mu f_d = 0.5 x 20 N) "
                          "from e ~4 mm; at 100 rad/s^2 the peg stalled 3-4 mm from the bore with 3 N of "
                          "pull. The jobs' references are rate-limited segments, so the gain never meets "
                          "a raw step in service")
    ktheta: float = param(100.0, 1.0, 2500.0,
                          doc="IK rotational stiffness k_theta [1/s^2]: same bandwidth as k_p")
    # --- JC task, eq. 23, and the regularizers (docs/controller.md) ----------------------------
    kq: float = param(25.0, 0.0, 400.0,
                      doc="JC posture gain k_q [1/s^2]: omega = 5 rad/s, half the IK bandwidth, so the "
                          "nullspace settles in ~1.2 s without exciting the Cartesian task")
    q_posture: list[float] = param([], -3.0, 3.8, length=(0, 7),
                                   doc="q_d of eq. 23 [rad]; empty = robot.q_ready (far from limits and "
                                       "singularities)")
    epsilon: float = param(1e-3, 0.0, 0.1,
                           doc="eps of eq. 1/24a: JC weight relative to IK in the range of J; << 1 so "
                               "the IK bias it causes stays ~0.1 %")
    posture_weight: float = param(100.0, 0.0, 1000.0,
                                  doc="nullspace posture term lambda_p ||qdd - qdd_d||^2_P, P = B - J^T "
                                      "Lambda J (tasks.PostureTask): the eps J^T w1 J of eq. 1 vanishes in "
                                      "the nullspace of J; P is zero on the tool's directions, so it holds "
                                      "whatever the weights and never competes with the tasks while no "
                                      "bound is active. When the joint-acceleration bounds bind, it "
                                      "decides what QP 24a gives up: at 1e-4 the nullspace (a blocked "
                                      "Cartesian command swung the elbow at the speed limits), at 100 "
                                      "the unreachable part of the command (docs/controller.md, section 7)")
    task_off_share: float = param(0.2, 0.0, 0.3,
                                  doc="a task's weight at or below this share of its axis is off (0), the "
                                      "rest renormalized (weights.task_activation; never below the agents' "
                                      "law's own off level, 0.00247 for sigma_w = 6, which the paper calls "
                                      "'complete deactivation'). The IK target K_p e at a few cm of error "
                                      "is 4-12x the admittance's F / Lambda_d, so a 10-20 % share of IK "
                                      "still decides the axis. Measured (in process, shipped policy, 15 N "
                                      "push): at the law's own level the tool moved at 0.13-0.66 F/C_d once "
                                      "w2 >= 0.9; 0.1: 0.77 F/C_d at the switch, 0.58 of F T / C_d over a "
                                      "6 N push of 1.5 s; 0.2: 0.93 and 0.60. 0 = the softmax as sent")
    tikhonov_qdd: float = param(1e-7, 1e-12, 1e-2,
                                doc="Tikhonov term on qdd (QP 24a): keeps the Hessian PD at "
                                    "singularities; the weights' own regularization (the idle-axis "
                                    "terms of stacked_tasks) is what sets an axis's share to zero")
    # --- torque law, eq. 4-7 -----------------------------------------------------------------
    cp: float = param(100.0, 0.0, 2500.0,
                      doc="c_p of eq. 5 [1/s^2]: same bandwidth as the IK task, corrects the drift of "
                          "the integrated q* from the measured q")
    cv: float = param(20.0, 0.0, 100.0, doc="c_v of eq. 5 [1/s]: 2 sqrt(c_p), critically damped")
    qstar_max_dev: float = param(0.05, 0.0, 1.0,
                                 doc="|q* - q| is clamped to this [rad] (and |dq* - dq| to 10x it per "
                                     "second) so a stale q* never builds a large feedback torque")
    # --- AC task, eq. 17-18 ------------------------------------------------------------------
    lambda_d_lin: float = param(2.0, 0.1, 100.0,
                                doc="Lambda_d translational [kg]: a light hand-guided feel. Eq. 17's time "
                                    "constant Lambda_d / C_d is the lag between the agents handing an axis "
                                    "to AC and the tool reaching F / C_d: with 5 kg (0.125 s) a 15 N push "
                                    "had 0.48 F / C_d when w2 reached 0.9; 2 kg (0.05 s): 0.77")
    lambda_d_rot: float = param(0.2, 0.001, 10.0,
                                doc="Lambda_d rotational [kg m^2]: ~Panda's rotational Cartesian inertia")
    cd_lin: float = param(40.0, 1.0, 500.0,
                          doc="C_d translational [N s/m]: 20 N -> 0.5 m/s (the tool-speed bound), tau "
                              "= Lambda_d/C_d = 0.05 s")
    cd_rot: float = param(10.0, 0.01, 50.0,
                          doc="C_d rotational [N m s/rad]: 5 N m -> 0.5 rad/s. A hand on link 7, ~0.1-0.2 m "
                              "above the tcp, guiding the tool sideways also applies r x F there: at 2 the "
                              "rotational agents' AC turned that into > 1 rad/s and tilted a pressing "
                              "polisher 68 deg in 1.5 s, which then plunged off the plate at the release (in "
                              "process, relocate scenario); at 10 it stays within 1 deg, 1.8 N force error")
    ac_form: str = param("consistent", choices=("consistent", "printed"),
                         doc="'printed' = eq. 18 as printed (-(C_d J + Lambda Jdot) dq), whose closed loop "
                             "is Lambda xdd = Lambda Lambda_d^-1 f_ext - C_d xd; 'consistent' = "
                             "Lambda(Lambda_d^-1(f_ext - C_d xd) - Jdot dq) - f_ext, which gives eq. 17 "
                             "exactly; both agree when Lambda = Lambda_d")
    # --- FC task, eq. 20-21, and QP 24b bounds (eq. 9) ---------------------------------------
    fd_max: list[float] = param([20.0, 20.0, 20.0, 5.0, 5.0, 5.0], 0.0, 100.0,
                                doc="bar f_d^L of eq. 21 [N, N m]: the wrench limits")
    f_max: list[float] = param([100.0, 100.0, 100.0, 25.0, 25.0, 25.0], 0.0, 500.0,
                               doc="|f| bounds of QP 24b [N, N m], a sanity bound on the commanded wrench. "
                                   "The contact force is bounded by FC itself (f_d <= fd_max, the force "
                                   "loop within 2 f_d) and the hand-guided motion by the tool-speed bound. "
                                   "f* is the wrench that gives the tool the tasks' acceleration (24b is "
                                   "weighted in Lambda^-1 f): pressing f_ctc along the tool axis takes "
                                   "(Lambda_L)_zz (Lambda_L^-1)_zz >= 1 times f_ctc there, plus lateral "
                                   "terms. With the paper's +-20 N / +-5 N m (its f_d bound), polishing at "
                                   "f_d = 20 N saturated f*, the force loop wound up and the plate felt "
                                   "16-22 N (2.2 N RMS over the circles); 0.04 N RMS with this bound")
    mu: float = param(0.5, 0.0, 2.0, doc="friction coefficient of the linearized cone U(mu) f <= 0 (eq. 9)")
    friction_cone: bool = param(True, doc="impose eq. 9 while in contact (|f_env^L_z| > contact_force)")
    contact_force: float = param(2.0, 0.0, 50.0,
                                 doc="[N] a sensed reaction above this on an axis is a contact: it sets the "
                                     "pressing direction of f_ctc on that axis and activates the cone")
    fc_friction_aware: bool = param(True,
                                    doc="a tangential reaction (local x, y) inside the friction cone of the "
                                        "normal one, |f_t| <= mu |f_n|, is friction, not a surface to press: "
                                        "f_ctc stays 0 along it (pressing 'against' rim friction pushes the "
                                        "peg off the hole)")
    agents_see_friction: bool = param(False,
                                      doc="False: agent/obs reports a tangential reaction that is "
                                          "friction (inside the cone of the normal one, the test above) as "
                                          "0 on that axis (contact.observed_f_env): rim friction under the "
                                          "pressing peg is no contact of the x-y axes, which keep IK "
                                          "guiding the peg to the hole (paper VI-B-1); True: the raw "
                                          "f_env^L (status always has it). Measured with the peg sliding "
                                          "on the rim: True 2/7 (the x-y agents went to FC, the peg "
                                          "stalled). Now that x_d reaches the bore's axis inside the mouth "
                                          "the peg barely rubs the rim: 6/6 either way (in process, trials "
                                          "0-5), so the earlier measurement is what keeps it")
    fc_damping_lin: float = param(400.0, 0.0, 5000.0,
                                  doc="c_f translational [N s/m] of FC (tasks.ContactForceTask: f_ctc = "
                                      "s f_d - c_f xdot along pressed axes): FC passive, in free motion "
                                      "along a pressed axis the tool moves at f_d / c_f (17 mm/s at the "
                                      "peg's 7 N) instead of accelerating under f_d; 0 in steady contact. "
                                      "Without it a peg freed from the rim slid into the bore at 0.12 m/s "
                                      "and hit the wall at 118 N. Pressing 20 N on a 5 kN/m table "
                                      "(tests/controller/test_blend.py) rings from 800 on (600: +-0.05 N): "
                                      "400 keeps 2x")
    fc_guard_speed: float = param(
        0.005, 0.0, 0.5,
        doc="[m/s] a guarded move along FC's pressed translational axes: moving faster than this, "
            "fc_guard_damping per m/s of the excess adds to c_f (tasks.ContactForceTask._guard_drag; "
            "0 = off). A peg freed from the rim slid down the bore at 25-40 mm/s under c_f alone and hit "
            "the bottom (or a jam) with 10 ms peaks of 45-68 N, over the real arm's 60 N reflex; guarded "
            "at 10 mm/s 42-49 N, at 5 mm/s 36-38 N (seed 0 trials 25, 32, 43, whole stack; "
            "docs/decisions/0016)")
    fc_guard_damping: float = param(
        1200.0, 0.0, 5000.0,
        doc="[N s/m] the guard's drag per m/s above fc_guard_speed: a freed peg then slides at about "
            "10 mm/s, the job's own guarded descent (job.peg.insert_speed). Its discrete gain "
            "(c_f + c_g) dt / Lambda stays at or below 1 for Lambda down to 1.6 kg")
    fc_damping_rot: float = param(0.0, 0.0, 100.0,
                                  doc="c_f rotational [N m s/rad] of FC: the jobs never press a moment")
    fc_ki: float = param(10.0, 0.0, 100.0,
                         doc="[1/s] integral gain of the contact-force loop of FC (tasks.ContactForceTask: "
                             "f_ctc = f_d + k_i int (f_d - |f_env|) where FC owns the axis, within +-f_d; "
                             "0 = eq. 20 open loop). Polishing at f_d = 20 N with a relocation (in process, "
                             "shipped policy): open loop 0.18 N RMS over the circles, 10/s 0.04 N. The loop "
                             "with a contact of damping c is stable for k_i < c / Lambda (33/s at c = 100 "
                             "N s/m, Lambda 3 kg: at 30/s a stiff table rang): 10/s keeps a 3x margin")
    fc_ki_max_speed: float = param(
        0.005, 0.0, 1.0,
        doc="[m/s] the force loop of fc_ki runs only while the tool stands along the pressed axis, "
            "|xdot^L| at or below this (translational axes; 0 = always); moving faster, its correction "
            "leaks back to 0. A peg sliding down the bore feels only the walls' 6-10 N of friction, and "
            "the loop raised FC's press to 2 f_d = 40 N against it: the freed peg reached the bore's "
            "bottom (or a jam) at 66-83 mm/s, 10 ms contact-force peaks 75-81 N there, over the FR3's "
            "60 N reflex (franka.upper_force_thresholds). Gated: 33-49 mm/s, 39-48 N (whole stack, seed 0 "
            "trials 98 and 63; docs/decisions/0014). A pressing tool stands (polishing's circles, the peg "
            "on the rim): the loop runs there as before")
    fd_default_sign: list[float] = param([0.0, 0.0, 1.0, 0.0, 0.0, 0.0], -1.0, 1.0,
                                         doc="pressing direction per L axis before any contact was sensed: "
                                             "along the tool axis (+z of the tcp), nothing elsewhere")
    fc_press_walls: bool = param(False,
                                 doc="True: on the axes whose fd_default_sign is 0, FC presses f_d against "
                                     "any reaction it senses there; False: it holds zero force there (a "
                                     "compliance), and f_d presses only along the tool axis. With True, a "
                                     "peg in a bore tilted 3.7 deg from where the job believes it was "
                                     "pressed 20 N into the bore wall and 5 N m against its tilt by the x-y "
                                     "and rotation agents, and wedged: the operator's 30 N pull could not "
                                     "draw it out (in process)")
    # --- joint limits (Del Prete, RA-L 2018) ---------------------------------------------------
    q_margin: float = param(0.02, 0.0, 0.2, doc="[rad] kept inside the URDF position limits")
    tcp_speed_share: float = param(0.9, 0.1, 1.0,
                                   doc="the joint-limit layer holds the tool tip's predicted speed below "
                                       "this share of robot.tcp_speed_max (the rest: the margin for the "
                                       "model and the one-period delay of the measured push)")
    tcp_brake_acc: float = param(2.0, 0.1, 50.0,
                                 doc="[m/s^2] a tool tip already faster than the bound is braked at this "
                                     "rate along its motion (limits.ToolSpeedLimit)")
    # --- safety, stale agents, fallback --------------------------------------------------------
    target_max_distance: float = param(0.3, 0.01, 2.0,
                                       doc="[m] a job/target farther than this from the tool is refused "
                                           "(counted): the jobs plan from where the tool is, so x_d stays "
                                           "within their tracking error (a few cm) of it")
    safe_blend_tau: float = param(0.5, 0.001, 10.0,
                                  doc="[s] time to ramp linearly between agent and safe weights (IK only, "
                                      "f_d = 0): within the 1-2 s task transitions of the paper")
    fallback_damping: list[float] = param([10.0, 10.0, 10.0, 10.0, 3.0, 3.0, 3.0], 0.0, 100.0,
                                          doc="[N m s/rad] fallback = g(q) - K_d dq: brakes 2 rad/s "
                                              "within the "
                                              "torque limits")
    power_tol: float = param(1e-3, 0.0, 10.0,
                             doc="[W] f_ctc^T xdot above this counts as a Theorem-4 violation")
    qp_max_iter: int = param(50, 5, 1000, doc="PIQP iterations; warm-started box QPs take 5-12")
    qp_eps_abs: float = param(1e-7, 1e-12, 1e-3, doc="PIQP absolute tolerance")
    qp_eps_rel: float = param(1e-7, 0.0, 1e-2, doc="PIQP relative tolerance")
    qp_active_set_iter: int = param(8, 0, 50,
                                    doc="box-only QPs: primal-dual active-set updates of the last step's "
                                        "active bounds before PIQP is called (qp.py); 1 is enough on "
                                        "~97 % of the steps with a bound active, 0 = closed form only")
    backend: str = param("compiled", choices=("compiled", "fused", "python"),
                         doc="which step runs: 'compiled', the fused step in C++ (native/, "
                             "compiled.py; the 1 kHz path); 'fused', the same in Python, the sums of "
                             "all the tasks in a few products in L (stacked_tasks.py, the compiled "
                             "step's reference); 'python', QP 24a and 24b assembled one task class at a "
                             "time from tasks_a and tasks_b (cost_tasks.py, the readable reference; "
                             "equal to 'fused' within 1e-9, several times slower)")
    tasks_a: list[str] = param(list(FUSED_TASKS[0]), length=TASK_LIST_LENGTHS,
                               doc="the tasks of QP 24a (x = qdd) for backend 'python', by name "
                                   "(cost_tasks.TASKS; a new one by cost_tasks.register)")
    tasks_b: list[str] = param(list(FUSED_TASKS[1]), length=TASK_LIST_LENGTHS,
                               doc="the tasks of QP 24b (x = f) for backend 'python', by name")
    lambda_damping: float = param(1e-8, 0.0, 1.0,
                                  doc="added to J B^-1 J^T (eigenvalues 1e-2..1e2) before inversion: "
                                      "Lambda stays finite at "
                                      "singularities")
