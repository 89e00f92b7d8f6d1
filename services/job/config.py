"""Configuration of the jobs (section ``job``): the trajectory planner's poses, speeds and tolerances.

The nominal fixture poses come from the work-cell description (the ``sim`` section: where the hole
block and the plate are clamped); the job never reads the simulator's ground truth.
"""

from __future__ import annotations

import dataclasses

from services.common.config import param, section

CONDITIONS = ("paper", "known-hole")  # the peg campaign's trial distributions (campaign.draw_trials)


@dataclasses.dataclass(frozen=True)
class PegJobConfig:
    approach_height: float = param(0.015, 0.002, 0.2, doc="peg tip above the nominal mouth at the approach "
                                                          "pose [m]")
    approach_tolerance: float = param(0.005, 0.0005, 0.05,
                                      doc="switch to insertion when within this of the approach pose [m]: "
                                          "lenient, so the peg usually touches down on the rim (paper)")
    insert_target_depth: float = param(0.025, 0.0, 0.1,
                                       doc="x_d below the nominal mouth during insertion [m]: past the "
                                           "success depth, inside the 30 mm bore. With the diagonal x_d "
                                           "of the earlier descent, 40 mm jammed tilted pegs on the rim "
                                           "(a z error turned into a sideways IK push through eq. 8); with "
                                           "x_d on the bore's axis from insert_align_depth on, 40 mm gives "
                                           "the same 6/6 and the same times (in process, trials 0-5)")
    insert_align_depth: float = param(0.005, 0.0, 0.05,
                                      doc="x_d reaches the bore's axis this far below the nominal mouth, "
                                          "then goes straight down it [m]. A diagonal to the bottom held "
                                          "x_d 1.2 mm off the axis with the peg 19 mm deep: IK pressed it "
                                          "into the wall and it wedged at 220 N; at the mouth itself the "
                                          "diagonal corrects the approach error before the peg reaches "
                                          "the rim, which it then never touches")
    success_depth: float = param(0.020, 0.002, 0.08, doc="tip this deep below the mouth = inserted [m]")
    retract_height: float = param(0.05, 0.0, 0.3, doc="tip above the mouth after a success [m]")
    resume_radius: float = param(0.015, 0.0, 0.1,
                                 doc="a job (re)started with the tool tip below the nominal mouth and "
                                     "within this of the nominal bore axis [m] has the peg in the bore (the "
                                     "bore's 10.25 mm radius, plus the hole's offset and tilt): it goes on "
                                     "from there, down the axis or waiting for the operator, instead of "
                                     "pulling the peg sideways toward the approach pose, which the bore "
                                     "holds while FC keeps pressing")
    insert_speed: float = param(0.01, 0.001, 0.5,
                                doc="descent speed of x_d during insertion [m/s], constant (a guarded "
                                    "move): the peg meets the rim at this speed, and in a rigid contact "
                                    "the impact scales with it (12 trials: 0.02 m/s min-jerk 80-170 N at "
                                    "1 kHz, 0.02 constant 78-101 N, 0.01 constant 42-48 N)")
    insert_max_lead: float = param(
        0.002, 0.0005, 0.05,
        doc="during insertion x_d leads the tip by at most this along the bore axis [m] (it goes on "
            "across it): IK then presses the rim with at most Lambda K_p times it (~6.5 N) and, when "
            "FC lets the axis go with the peg free, pulls it at most K_p lead / K_v (30 mm/s). A descent "
            "that ran on while FC held the peg on the rim left x_d 11 mm below it, and IK drove the "
            "freed peg onto the rim at 85 mm/s: 58-64 N over 10 ms (seed 0 trial 11, whole stack)")
    align_depth: float = param(0.002, 0.0, 0.05,
                               doc="with the tip this far below the nominal mouth, the job's target yields "
                                   "to the sensed side force and moment (services/job/accommodation.py) [m]")
    align_gain: float = param(5e-4, 0.0, 0.1,
                              doc="target shift rate per newton of side force [m/(N s)]: IK's ~3 kN/m "
                                  "gives the side force a time constant of ~0.6 s; 0 = off")
    align_gain_rot: float = param(0.02, 0.0, 10.0,
                                  doc="target tilt rate per newton-metre of tilting moment "
                                      "[rad/(N m s)]; 0 = off")
    align_max_shift: float = param(0.003, 0.0, 0.02,
                                   doc="the shift's bound [m]: the hole's offset and the bore's tilt over "
                                       "its depth (1 mm + 30 mm x tan 3.7 deg)")
    align_max_tilt_deg: float = param(6.0, 0.0, 20.0, doc="the tilt's bound [deg]: the bore's tilt and more")
    insert_timeout_s: float = param(20.0, 1.0, 600.0, doc="insertion phase longer than this = failure")
    approach_error_mm: float = param(12.3, 0.0, 40.0,
                                     doc="mean error of the taught approach pose in x-y [mm]: each cycle "
                                         "draws |N(approach_error_mm, approach_error_sd_mm)| in a random "
                                         "direction (seeded by job.seed; a job/control START gives its own), "
                                         "and the peg touches down that far off the bore's axis (Table VI: "
                                         "12.30 mm)")
    approach_error_sd_mm: float = param(4.24, 0.0, 20.0, doc="standard deviation of that error [mm]")
    insertions: int = param(2, 1, 100,
                            doc="insertions per cycle (Fig. 7): after each the job waits for the operator to "
                                "pull the peg out by hand, then returns to the approach pose (home after "
                                "the last)")
    disengage_wait_s: float = param(10.0, 0.0, 600.0,
                                    doc="no operator this long after an insertion: the job retracts the peg "
                                        "itself [s]. Its retract fights FC, which keeps pressing while the "
                                        "bore's walls hold the peg (one step at 296 N seen in process), so "
                                        "every insertion waits for the operator's hand first")


@dataclasses.dataclass(frozen=True)
class PolishJobConfig:
    contact_depth: float = param(0.01, 0.0, 0.05, doc="x_d below the plate top while polishing [m]")
    circle_radius: float = param(0.03, 0.0, 0.1, doc="radius of the polishing circles [m]")
    circle_period_s: float = param(4.0, 0.5, 60.0, doc="one circle takes this long [s]")
    circles: int = param(2, 1, 100, doc="circles per zone before the job ends the zone")
    touch_height: float = param(0.005, 0.0, 0.05, doc="the guarded descent starts this far above the "
                                                      "plate top [m]")
    touch_speed: float = param(0.01, 0.001, 0.2,
                               doc="constant speed of x_d from touch_height down to the pressed pose [m/s]: "
                                   "in a rigid contact the touch-down impact scales with it (a min-jerk "
                                   "descent met the plate at ~0.05 m/s: 156 N for one step)")
    settle_s: float = param(1.0, 0.0, 10.0,
                            doc="the circles start once the tool has pressed this long [s]: the agents "
                                "need ~1 s to hand z from IK to FC (sigma_w = 6), and circles started "
                                "0.3 s after the touch ran at 9 N RMS from f_d for 0.5 s while IK's "
                                "share still pressed x_d into the plate")
    hold_s: float = param(1.0, 0.0, 30.0, doc="after a release, hold the taught pose this long [s]")
    approach_height: float = param(0.03, 0.005, 0.3, doc="tool tip above the plate before contact [m]")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    conditions: str = param("paper", choices=CONDITIONS,
                            doc="peg-in-hole trials (`a3cqp eval peg-in-hole --conditions`): "
                                "`paper`, the hole is not where the job believes (sim.peg.position_error, "
                                "tilt_deg) and the taught approach is off (job.peg.approach_error_mm), so "
                                "the peg touches down as misaligned as Table VI's; `known-hole`, the job "
                                "is told the hole's pose (max_offset ... max_approach_tilt_deg)")
    max_offset: float = param(0.008, 0.0, 0.05, doc="known-hole: hole moved up to this far in x-y per "
                                                    "trial [m] (the job is told where)")
    max_tilt_deg: float = param(3.0, 0.0, 10.0, doc="known-hole: hole tilted up to this per trial [deg]")
    tolerance_min: float = param(0.004, 0.0005, 0.05, doc="lenient approach tolerance, lowest [m]")
    tolerance_max: float = param(0.014, 0.0005, 0.05, doc="lenient approach tolerance, highest [m]")
    max_approach_error: float = param(0.015, 0.0, 0.05,
                                      doc="known-hole: error of the taught approach pose up to this in "
                                          "x-y [m]")
    max_approach_tilt_deg: float = param(5.0, 0.0, 15.0, doc="known-hole: tilt error of the approach pose "
                                                             "up to this [deg]; the job re-orients the peg "
                                                             "to the known hole before touch-down")
    polish_zone_offset: float = param(0.02, 0.0, 0.1, doc="polishing: the first zone's centre lies up to "
                                                          "this far from the plate's in x and y [m]")
    trial_sim_s: float = param(40.0, 1.0, 600.0, doc="a trial longer than this in sim time fails (polishing "
                                                     "with three relocations takes ~36 s, the peg's two "
                                                     "insertions and a disengagement ~18 s)")
    trial_wall_s: float = param(900.0, 5.0, 3600.0,
                                doc="a trial longer than this in wall time fails: a stuck stack, not a slow "
                                    "machine (a 36 s polishing trial took over 240 s with four stacks "
                                    "on two cores)")


@section("job")
class JobConfig:
    speed: float = param(0.10, 0.005, 1.0, doc="Cartesian speed of free-motion segments [m/s] (gentle, "
                                                "well inside the Panda's limits)")
    arrive_tolerance: float = param(0.004, 0.0005, 0.05, doc="a free-motion target is reached within "
                                                             "this [m]")
    phase_timeout_s: float = param(30.0, 1.0, 3600.0, doc="any phase longer than this = failure")
    cycles: int = param(1, 0, 100000, doc="job cycles before the job stops (0: forever)")
    seed: int = param(0, 0, 2**31 - 1, doc="seed of the job's own draws (the peg's approach error per cycle)")
    guide_force: float = param(5.0, 0.5, 50.0, doc="sensed |f_ope| above this [N] = the operator's hand "
                                                   "leads the tool")
    release_s: float = param(0.5, 0.05, 10.0, doc="|f_ope| below guide_force this long = the hand let go [s]")
    contact_force: float = param(2.0, 0.1, 50.0,
                                 doc="sensed |f_env| along the tool axis above this [N] = the tool touches "
                                     "the work (the peg's insertion is timed from the first such contact; "
                                     "the polisher's circles wait for it)")
    peg: PegJobConfig = param(None, doc="collaborative peg-in-hole")
    polish: PolishJobConfig = param(None, doc="collaborative polishing")
    eval: EvalConfig = param(None, doc="evaluation campaigns (`a3cqp eval`)")
