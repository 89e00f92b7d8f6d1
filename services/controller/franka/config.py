"""Parameters of the real-arm backend: a Franka Research 3 driven through libfranka's FCI.

The FR3's own figures (limits, rotor inertia) live here and replace the Panda's of the ``robot``
section when ``robot.kind`` is ``franka`` (:func:`services.common.robots.fr3_description.fr3_robot_config`);
everything else (the controller's gains, the agents, the jobs) is the same on either backend.
"""

from __future__ import annotations

from services.common.config import param, section


@section("franka")
class FrankaConfig:
    address: str = param("127.0.0.1", doc="the arm's FCI address (the Control box's shop-floor network "
                                           "address on a real FR3, docs/robot.md; franka-sim: loopback)")
    realtime: str = param("ignore", choices=("ignore", "enforce"),
                          doc="libfranka's RealtimeConfig: 'enforce' needs a PREEMPT_RT kernel and the "
                              "rights to run SCHED_FIFO (docs/robot.md); 'ignore' runs on any kernel")
    dq_max: list[float] = param([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26], 0.0, 10.0,
                                doc="FR3 joint velocity limits [rad/s] (datasheet; franka_description)")
    ddq_max: list[float] = param([10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0], 0.0, 50.0,
                                 doc="FR3 joint acceleration limits [rad/s^2] (datasheet)")
    tau_max: list[float] = param([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0], 0.0, 100.0,
                                 doc="FR3 joint torque limits [N m] (datasheet)")
    armature: list[float] = param([0.195, 0.195, 0.195, 0.195, 0.074, 0.074, 0.074], 0.0, 5.0,
                                  doc="rotor inertia added to the diagonal of B [kg m^2]: the armature of "
                                      "the MJCF that franka-sim runs (Menagerie); franka_description's "
                                      "URDF has none. Check it against your arm (docs/robot.md)")
    tau_rate_max: float = param(1000.0, 1.0, 1000.0,
                                doc="[N m/s] the FCI's torque-rate limit (libfranka: kMaxTorqueRate); the "
                                    "command contract keeps every joint's change below "
                                    "tau_rate_share of it per cycle")
    tau_rate_share: float = param(0.9, 0.1, 1.0,
                                  doc="share of tau_rate_max the commanded torque may change per second: "
                                      "the rest is the margin for the cycles libfranka itself interpolates")
    q_guard: float = param(0.005, 0.0, 0.1,
                           doc="[rad] a measured joint closer than this to its URDF limit stops the motion "
                               "(the controller's own bounds keep q_margin = controller.q_margin inside)")
    dq_guard_share: float = param(0.95, 0.1, 1.0,
                                  doc="a measured joint speed above this share of dq_max stops the motion "
                                      "before the arm's own velocity reflex does")
    # Collision behaviour (libfranka set_collision_behavior): the reflex stops the arm when the
    # estimated external wrench exceeds the upper thresholds. The jobs press at most
    # controller.fd_max (20 N) and an operator's hand adds up to sim.operator_max_force; the
    # thresholds leave that and stop a real collision.
    lower_torque_thresholds: list[float] = param([40.0, 40.0, 36.0, 36.0, 24.0, 20.0, 16.0], 0.0, 200.0,
                                                 doc="[N m] joint contact detection (state flags only)")
    upper_torque_thresholds: list[float] = param([60.0, 60.0, 54.0, 54.0, 30.0, 25.0, 20.0], 0.0, 200.0,
                                                 doc="[N m] joint reflex: the arm stops above these")
    lower_force_thresholds: list[float] = param([40.0, 40.0, 40.0, 15.0, 15.0, 15.0], 0.0, 200.0,
                                                doc="[N, N m] Cartesian contact detection (flags only)")
    upper_force_thresholds: list[float] = param([60.0, 60.0, 60.0, 20.0, 20.0, 20.0], 0.0, 200.0,
                                                doc="[N, N m] Cartesian reflex: at most 60 N (libfranka's "
                                                    "examples use 20-25 N; the jobs press 20 N, a hand "
                                                    "pulls up to 30 N more). The simulated campaigns "
                                                    "count their trials above these "
                                                    "(trials_over_collision_threshold)")
    auto_recover: bool = param(False,
                               doc="after a fault, recover (automatic_error_recovery) and resume holding the "
                                   "current pose without waiting for `a3cqp recover`; off: a person looks "
                                   "first, as on a real cell")
    auto_recover_max: int = param(3, 0, 100, doc="automatic recoveries in a row before it waits for a person")
    recover_settle_s: float = param(0.2, 0.0, 5.0,
                                    doc="[s] wait after automatic_error_recovery before torque control "
                                        "restarts (the arm's brakes and state settle)")
    answer_max_age_steps: int = param(200, 10, 10_000,
                                      doc="[cycles] an agent's answer or a job target older than this (from "
                                          "the observation it answers to the cycle that would use it) is "
                                          "stale: the agents' weights blend to the safe ones, a target is "
                                          "refused. The simulator's lockstep waits; a real arm does not, and "
                                          "with the whole stack on 2 cores (franka-sim beside it) answers "
                                          "came 70-400 ms late at times: at 60 ms (clock.agent_stale_steps "
                                          "+ one period) 13-82 % of the 100 Hz steps had fresh weights. "
                                          "The weights move over the 1-2 s of a task transition, so 200 ms "
                                          "costs little")
    ft_timeout_s: float = param(0.05, 0.002, 5.0,
                                doc="[s] an F/T reading older than this is no measurement: the force tasks "
                                    "(AC, FC) are off and the agents see zero contact (docs/robot.md)")
    status_period_s: float = param(0.1, 0.01, 10.0, doc="robot/status publication period [s]")
    warmup_cycles: int = param(100, 0, 10_000,
                               doc="cycles after a (re)start that success_rate_min ignores: libfranka's "
                                   "rate counts the window before the loop ran")
    loop_priority: int = param(80, 0, 99,
                               doc="SCHED_FIFO priority of the loop's process (0 = the normal scheduler); "
                                   "a3cqp franka-sim runs the simulated arm at 70, below it. Needs root or "
                                   "CAP_SYS_NICE: without, it says so once and runs at normal priority. "
                                   "Measured with the whole stack on 2 cores, 20 s: 0.97 median success "
                                   "with franka-sim at normal priority (its 1 kHz fell to 610 Hz), 1.00 "
                                   "with it at 70 (987 Hz)")
    gil_switch_interval_s: float = param(0.0002, 1e-5, 0.005,
                                         doc="[s] sys.setswitchinterval of the loop's process, whose only "
                                             "other thread is the fault queue's feeder: how long that "
                                             "one may hold the interpreter when readOnce returns "
                                             "(CPython's 5 ms default cost a loop beside one busy thread "
                                             "30 % of its cycles)")
    joints_decimation: int = param(1, 1, 1000,
                                   doc="state/joints every N cycles (1 = 1 kHz, as the simulator publishes "
                                       "it); on the real arm no service needs it faster than the "
                                       "dashboard and the recorder do")
    publish_queue: int = param(4096, 16, 1_000_000,
                               doc="records in the shared ring from the loop to the bus side (4 s at "
                                   "1 kHz); when the bus side falls behind the oldest are overwritten "
                                   "(counted as publish_dropped), the loop never waits")
