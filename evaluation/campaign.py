"""Evaluation campaigns on the whole distributed stack: trials of a job in lockstep.

A *lane* is one complete stack (sim, controller, six agents, job) under its own robot name on a
shared router, started with the launcher's :class:`Supervisor`.  Each trial: the job is told the
trial's fixture pose and approach tolerance (``job/control``), the sim is reset with the trial's
seed and hole perturbation (``sim/control``), and the lane watches ``job/event``, ``truth/…`` and
``controller/status`` of that episode until the job reports success or failure (or the trial runs
past its sim-time limit).  Lanes run side by side when the machine allows.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path
from statistics import NormalDist

import numpy as np

from a3cqp.v1 import control_pb2, job_pb2, state_pb2
from services.common.bus import ENV_CONNECT, ENV_ROBOT, Bus
from services.common.config import CONFIG_ENV_VAR
from services.common.keys import AXES
from services.job.config import CONDITIONS
from services.job.peg_in_hole import approach_error
from services.launcher.compose import ServiceSpec
from services.launcher.supervisor import LaunchError, Supervisor
from services.sim.scenes import seeded_hole_offset

CONTROLLERS = ("adaptive", "ik", "blend", "rule")
# job -> (scene, extra services): the operator pulls each inserted peg out by hand (Fig. 7) and
# relocates the polisher three times (Fig. 8).
JOB_SETUPS = {"peg-in-hole": ("peg_in_hole", (("operator", "disengage"),)),
              "polishing": ("polishing", (("operator", "relocate3"),))}
AGENT_MODE = {"adaptive": "learned", "ik": "ik", "blend": "blend", "rule": "rule"}


@dataclasses.dataclass(frozen=True)
class TrialSpec:
    index: int
    seed: int
    offset: tuple[float, float, float, float, float]  # where the hole is: dx dy dz [m], tilt_x tilt_y [rad]
    tolerance: float                                 # approach tolerance [m]
    approach_error: tuple[float, float, float, float]  # taught approach error dx dy [m], tilts [rad]
    zone: tuple[float, float] = (0.0, 0.0)  # polishing: the first zone's centre from the plate's [m]
    belief: tuple[float, float, float, float, float] | None = None  # where the job believes it (None: offset)


TILT_STRATA = 10  # each block of this many consecutive trials draws its hole tilts one per stratum


def stratified_tilts(n: int, seed: int, peg_cfg) -> list[float]:
    """The hole tilts [rad] of a campaign's ``n`` trials: |N(tilt_deg, tilt_sd_deg)| drawn by blocks
    of ``TILT_STRATA`` consecutive trials, one per probability stratum of the normal in each block
    (a Latin-hypercube draw), in a seeded order. The distribution is the simulator's; the strata make
    100 trials reproduce its spread (seed 0's plain draws had 3.65 ± 0.38°, 16 % low). Trial i's tilt
    depends only on the seed and i, not on ``n``, so the first trials of a campaign are the same in a
    shorter one."""
    rng = np.random.default_rng([seed, 2])
    normal = NormalDist(peg_cfg.tilt_deg, peg_cfg.tilt_sd_deg)
    tilts = []
    while len(tilts) < n:
        strata = (rng.permutation(TILT_STRATA) + rng.uniform(size=TILT_STRATA)) / TILT_STRATA
        tilts += [math.radians(abs(normal.inv_cdf(min(max(u, 1e-12), 1 - 1e-12)))) for u in strata]
    return tilts[:n]


def _polar(rng, radius: float) -> tuple[float, float]:
    angle = rng.uniform(0, 2 * np.pi)
    return radius * np.cos(angle), radius * np.sin(angle)


def draw_trials(n: int, seed: int, cfg, conditions: str = "paper") -> list[TrialSpec]:
    """Seeded trials. ``paper``: the hole is not where the job believes. It is clamped as the
    simulator draws it (``sim.peg.position_error``, ``tilt_deg``; the tilts stratified,
    :func:`stratified_tilts`) and the job knows only the nominal pose; the taught approach pose is
    off by ``job.peg.approach_error_mm``, so the peg meets the fixture as misaligned as Table VI's
    touch-downs. ``known-hole``: the job is told the hole's true
    pose (offset in a disc, tilt up to ``max_tilt_deg``) and re-orients the peg before touch-down."""
    if conditions not in CONDITIONS:
        raise ValueError(f"conditions {conditions!r}: one of {CONDITIONS}")
    ev, peg = cfg.job.eval, cfg.job.peg
    rng = np.random.default_rng(seed)
    tilts = stratified_tilts(n, seed, cfg.sim.peg)
    trials = []
    for i in range(n):
        tolerance = rng.uniform(ev.tolerance_min, ev.tolerance_max)
        if conditions == "paper":
            dx, dy, dz, tilt_x, tilt_y = seeded_hole_offset(cfg.sim.peg, rng)  # its tilt's direction
            phi = math.atan2(tilt_y, tilt_x)
            offset, belief = (dx, dy, dz, tilts[i] * math.cos(phi), tilts[i] * math.sin(phi)), (0.0,) * 5
            error = approach_error(rng, peg)
            error_tilt = (0.0, 0.0)
        else:
            position = _polar(rng, ev.max_offset * np.sqrt(rng.uniform()))
            tilt = _polar(rng, np.radians(ev.max_tilt_deg) * rng.uniform())
            error = _polar(rng, ev.max_approach_error * np.sqrt(rng.uniform()))
            error_tilt = _polar(rng, np.radians(ev.max_approach_tilt_deg) * rng.uniform())
            offset, belief = (*position, 0.0, *tilt), None
        trials.append(TrialSpec(i, seed * 1000 + i, tuple(float(v) for v in offset), float(tolerance),
                                tuple(float(v) for v in (*error, *error_tilt)),
                                belief=None if belief is None else tuple(float(v) for v in belief)))
    zones = np.random.default_rng([seed, 1]).uniform(-1.0, 1.0, (n, 2)) * ev.polish_zone_offset
    return [dataclasses.replace(t, zone=(float(x), float(y)))
            for t, (x, y) in zip(trials, zones, strict=True)]


def fixture_pose(cfg, offset) -> tuple[np.ndarray, np.ndarray]:
    """Mouth position and orientation (xyzw) of the hole block moved by ``offset`` (as the sim does:
    tilts about the W x and y axes through the mouth)."""
    from scipy.spatial.transform import Rotation

    peg = cfg.sim.peg
    mouth = np.array([peg.hole_xy[0], peg.hole_xy[1], peg.mouth_height]) + np.array(offset[:3])
    quat = Rotation.from_euler("xy", offset[3:5]).as_quat()  # scipy: xyzw
    return mouth, quat


def lane_specs(robot: str, controller: str, job: str = "peg-in-hole",
               log_level: str = "WARNING") -> list[ServiceSpec]:
    env = {ENV_ROBOT: robot}
    scene, extra = JOB_SETUPS[job]
    mode = AGENT_MODE[controller]
    base = ["a3cqp", "--log-level", log_level]
    specs = [ServiceSpec("controller", base + ["controller", "--clock", "lockstep"], environment=env,
                         liveliness="controller")]
    specs += [ServiceSpec(f"agent-{a}", base + ["agent", "--axis", a, "--mode", mode], environment=env,
                          liveliness=f"agent-{a}") for a in AXES]
    specs.append(ServiceSpec("job", base + ["job", job, "--cycles", "1"], environment=env,
                             liveliness="job"))
    specs += [ServiceSpec(args[0], base + list(args), environment=env, liveliness=args[0]) for args in extra]
    specs.append(ServiceSpec("sim", base + ["sim", "--scene", scene, "--clock", "lockstep"],
                             environment=env, liveliness="sim"))
    return specs


class Lane:
    """One stack and the bus session that steers and watches it."""

    def __init__(self, index: int, cfg, router: str, controller: str, run_dir: Path,
                 job: str = "peg-in-hole"):
        self.index, self.cfg, self.job = index, cfg, job
        self.scene = JOB_SETUPS[job][0]
        self.robot = f"eval{index}"
        lane_cfg = dataclasses.replace(cfg.bus, robot=self.robot)
        self.lane_cfg = type(cfg)(sections={**cfg.sections, "bus": lane_cfg}, source=cfg.source)
        # every service of the lane reads the campaign's configuration file
        self.supervisor = Supervisor(lane_specs(self.robot, controller, job), run_dir / self.robot,
                                     {ENV_CONNECT: router, CONFIG_ENV_VAR: str(Path(cfg.source).resolve())},
                                     console=False)
        self.bus = Bus(f"eval-{index}", self.lane_cfg, health=False, connect=[router])
        self.bus.watch_alive(self.supervisor.on_alive)
        self.cond = threading.Condition()
        self.episode = 0
        self.events: list[job_pb2.JobEvent] = []
        self.truth: list[state_pb2.Truth] = []
        self.status: list[tuple] = []
        # (episode, 1 kHz peak [N], 10 ms peak [N], the job's phase)
        self.contact_force: list[tuple[int, float, float, str]] = []
        keys = self.bus.keys
        self.pub_job = self.bus.publisher(keys.job_control)
        self.pub_sim = self.bus.publisher(keys.sim_control)
        self.bus.subscribe(keys.job_event, job_pb2.JobEvent, self._on_event)
        self.bus.subscribe(keys.truth(self.scene), state_pb2.Truth, self._on_truth)
        self.bus.subscribe(keys.controller_status, control_pb2.ControllerStatus, self._on_status)

    def start(self) -> None:
        for running in self.supervisor.services.values():
            self.supervisor.start(running)
        for running in self.supervisor.services.values():
            self.supervisor.wait_healthy(running)

    def stop(self) -> None:
        self.supervisor.down()
        self.bus.close()

    # -- collectors (Zenoh threads) --------------------------------------------------------
    def _on_event(self, msg, _key) -> None:
        with self.cond:
            self.events.append(msg)
            self.cond.notify_all()

    def _on_truth(self, msg, _key) -> None:
        with self.cond:
            self.truth.append(msg)

    def _on_status(self, msg, _key) -> None:
        sample = (msg.episode, msg.stamp.sim_time, np.array(msg.weights_local), np.array(msg.f_d),
                  np.array(msg.e_x_local), np.array(msg.f_env_local), np.array(msg.f_ope_local),
                  msg.phase, msg.power_violations, np.array(msg.pose.position))
        with self.cond:
            self.contact_force.append((msg.episode, msg.contact_force_peak, msg.contact_force_peak_10ms,
                                       msg.phase))
            self.status.append(sample)
            self.episode = max(self.episode, msg.episode)
            self.cond.notify_all()

    # -- one trial -------------------------------------------------------------------------
    def _control(self, msg) -> None:
        msg.stamp.wall_time = time.time()
        (self.pub_job if isinstance(msg, job_pb2.JobControl) else self.pub_sim).put(msg)

    def run_trial(self, spec: TrialSpec, sim_limit_s: float, wall_limit_s: float) -> dict:
        start = job_pb2.JobControl(command=job_pb2.JobControl.START, job=self.job)
        if self.job == "polishing":  # the plate as it is; the job starts polishing at the trial's zone
            plate = self.cfg.sim.polish
            start.fixture.position.extend([plate.plate_xy[0] + spec.zone[0], plate.plate_xy[1] + spec.zone[1],
                                           plate.top_height])
            start.fixture.quaternion.extend([0.0, 0.0, 0.0, 1.0])
        if self.job == "peg-in-hole":  # the job is told where it believes the hole is
            mouth, quat = fixture_pose(self.cfg, spec.offset if spec.belief is None else spec.belief)
            start.approach_tolerance = spec.tolerance
            start.approach_error.extend(spec.approach_error)
            start.fixture.position.extend(mouth.tolist())
            start.fixture.quaternion.extend(quat.tolist())
        with self.cond:
            n_events = len(self.events)
            episode = self.episode + 1
        self._control(start)
        with self.cond:  # the job acknowledges before the sim resets: the trial starts cleanly
            if not self.cond.wait_for(lambda: any(e.phase == "started" for e in self.events[n_events:]), 30):
                raise LaunchError(f"{self.robot}: the job did not acknowledge job/control")
            self.status = [s for s in self.status if s[0] >= episode]
            self.truth = [t for t in self.truth if t.episode >= episode]
            self.contact_force = [f for f in self.contact_force if f[0] >= episode]
        reset = control_pb2.SimControl(command=control_pb2.SimControl.RESET, scene=self.scene, seed=spec.seed)
        if self.job == "peg-in-hole":
            reset.hole_offset.extend(spec.offset)
        self._control(reset)
        deadline = time.monotonic() + wall_limit_s
        outcome = None
        with self.cond:
            while outcome is None:
                done = [e for e in self.events if e.episode == episode and _ends_trial(self.job, e)]
                latest = max((s[1] for s in self.status if s[0] == episode), default=None)
                first = min((s[1] for s in self.status if s[0] == episode), default=None)
                if done:
                    outcome = done[0]
                elif latest is not None and latest - first > sim_limit_s:
                    outcome = job_pb2.JobEvent(kind=job_pb2.JobEvent.FAILURE, reason="sim-time limit")
                elif time.monotonic() > deadline:
                    outcome = job_pb2.JobEvent(kind=job_pb2.JobEvent.FAILURE, reason="wall-time limit")
                else:
                    self.cond.wait(0.5)
            status = [s for s in self.status if s[0] == episode]
            truth = [t for t in self.truth if t.episode == episode]
            events = [e for e in self.events if e.episode == episode]
            peaks = contact_peaks([c[1:] for c in self.contact_force if c[0] == episode],
                                  collision_threshold(self.cfg))
        if self.job == "polishing":
            return {**polish_row(spec, outcome, status, truth, events), **peaks}
        return {**trial_row(spec, outcome, status, truth, events, self.cfg.job.peg.insertions), **peaks}


def _ends_trial(job: str, event) -> bool:
    """A failure, or the job done: the peg's insertions and disengagements, the polished zones."""
    if event.kind == job_pb2.JobEvent.FAILURE:
        return True
    return event.kind == job_pb2.JobEvent.PHASE and event.phase == "done"


def collision_threshold(cfg) -> float:
    """The real arm's translational collision-reflex threshold [N]: the largest of
    ``franka.upper_force_thresholds[:3]`` (libfranka's set_collision_behavior; the FR3 stops when
    its estimated external force exceeds it)."""
    return float(max(cfg.franka.upper_force_thresholds[:3]))


def contact_peaks(peaks: list[tuple], threshold: float | None = None) -> dict:
    """The largest sensed contact force of a trial at every control step, and of its mean over 10
    steps (10 ms), from the (peak, 10 ms peak[, the job's phase]) that each ``controller/status``
    carries for the steps it covers; ``peak_contact_force_10ms_phase`` names the phase in which the
    10 ms peak came (empty without phases). PyBullet's contacts are rigid: a tool that stops within
    one step at speed v feels about Lambda v / dt for that step (3.6 kg at 35 mm/s: 126 N), which a
    real arm's joint and tool compliance spreads over milliseconds; the 10 ms mean is the force that
    lasts.

    With ``threshold`` (:func:`collision_threshold`), ``over_collision_threshold`` is 1 when the 10 ms
    peak exceeds it: a real FR3's collision reflex would have stopped the trial. The 10 ms peak, not
    the 1 kHz one, because the reflex acts on the arm's filtered estimate of the external wrench
    (from the joint torques, low-passed over milliseconds), not on one rigid-contact step."""
    out = {"peak_contact_force_n": round(max((p[0] for p in peaks), default=0.0), 3),
           "peak_contact_force_10ms_n": round(max((p[1] for p in peaks), default=0.0), 3)}
    at_peak = max(peaks, key=lambda p: p[1], default=())
    out["peak_contact_force_10ms_phase"] = at_peak[2] if len(at_peak) > 2 else ""
    if threshold is not None:
        out["over_collision_threshold"] = int(out["peak_contact_force_10ms_n"] > threshold)
    return out


def polish_row(spec: TrialSpec, outcome, status: list, truth: list, events: list) -> dict:
    """Force tracking while polishing in contact, time in contact, relocations followed."""
    polishing = [s for s in status if s[7] == "polish"]
    contact = [s for s in polishing if abs(s[5][2]) > 1.0]
    errors = [abs(s[5][2]) - s[3][2] for s in contact]  # |f_env,z| - f_d,z
    guided = [np.linalg.norm(s[6][:3]) for s in status if s[7] == "guided"]
    success = outcome.kind != job_pb2.JobEvent.FAILURE
    return {
        "trial": spec.index, "seed": spec.seed, "success": int(success),
        "force_rms_error_n": round(float(np.sqrt(np.mean(np.square(errors)))), 3) if errors else float("nan"),
        "time_in_contact": round(len(contact) / len(polishing), 3) if polishing else 0.0,
        "relocations": sum(1 for e in events if e.kind == job_pb2.JobEvent.PHASE and e.phase == "hold"),
        "operator_effort_n": round(float(np.mean(guided)), 3) if guided else 0.0,
        "power_violations": int(status[-1][8] - status[0][8]) if status else 0,
        "joint_speed_share_max": joint_speed_share(truth),
        "reason": outcome.reason,
        "_series": status, "_truth": truth,
    }


def joint_speed_share(truth: list) -> float:
    """The largest |dq| / dq_max of any joint over the trial (the sim's 100 Hz truth)."""
    return round(max((t.joint_speed_share for t in truth), default=0.0), 3)


def fc_force_error_pct(status: list, still_m_s: float = 1e-3) -> float:
    """How well FC held f_d in the peg's steady contact: the RMS of |f_env,z| - f_d over the 100 Hz
    samples where FC owns the tool axis (w3 >= 0.99), the tool presses (|f_env,z| > 2 N) and stands
    (moved less than ``still_m_s`` since the previous sample: a peg sliding down the bore feels only
    the wall's friction), with f_d steady (changed by < 0.1 N), in % of the mean f_d there (nan: no
    such sample)."""
    errors, f_ds = [], []
    for prev, s in zip(status[:-1], status[1:], strict=True):
        w3z, f_d, f_z = s[2][8], s[3][2], abs(s[5][2])
        dt = s[1] - prev[1]
        still = dt > 0 and np.linalg.norm(s[9] - prev[9]) < still_m_s * dt
        if w3z >= 0.99 and f_z > 2.0 and f_d > 0.0 and abs(f_d - prev[3][2]) < 0.1 and still:
            errors.append(f_z - f_d)
            f_ds.append(f_d)
    if not errors:
        return float("nan")
    return round(100.0 * float(np.sqrt(np.mean(np.square(errors))) / np.mean(f_ds)), 2)


def _touchdown(truth: list, after: float) -> state_pb2.Truth | None:
    """The first truth sample at or after sim time ``after`` with the peg touching the fixture."""
    return next((t for t in truth if t.stamp.sim_time >= after and (t.in_contact or t.insertion_depth_m > 0)),
                None)


def trial_row(spec: TrialSpec, outcome, status: list, truth: list, events: list, insertions: int) -> dict:
    """One trial of the collaborative cycle: each insertion (timed by the job from the first sensed
    contact to the success depth), each disengagement by the operator's hand, the misalignment at the
    first touch-down (the simulator's truth)."""
    succeeded = [e for e in events if e.kind == job_pb2.JobEvent.SUCCESS]
    starts = [e for e in events if e.kind == job_pb2.JobEvent.PHASE and e.phase == "insert"]
    disengaged = [e for e in events if e.kind == job_pb2.JobEvent.PHASE and e.reason == "disengaged"]
    success = outcome.kind != job_pb2.JobEvent.FAILURE and len(succeeded) >= insertions
    touch = _touchdown(truth, starts[0].stamp.sim_time) if starts else None
    second = _touchdown(truth, starts[1].stamp.sim_time) if len(starts) > 1 else None
    f_ope = [np.linalg.norm(s[6][:3]) for s in status if s[7] == "disengage"]
    violations = (status[-1][8] - status[0][8]) if status else 0
    times = [round(e.duration_s, 3) for e in succeeded] + [float("nan")] * 2

    def misalignment(t, field):
        return round(getattr(t, field), 3) if t is not None else float("nan")

    return {
        "trial": spec.index, "seed": spec.seed, "success": int(success),
        "insertions": len(succeeded), "disengagements": len(disengaged),
        "insertion_time_s": times[0], "insertion2_time_s": times[1],
        "translation_misalignment_mm": misalignment(touch, "translation_misalignment_mm"),
        "rotation_misalignment_deg": misalignment(touch, "rotation_misalignment_deg"),
        "translation2_misalignment_mm": misalignment(second, "translation_misalignment_mm"),
        "rotation2_misalignment_deg": misalignment(second, "rotation_misalignment_deg"),
        "hole_dx_mm": round(spec.offset[0] * 1e3, 3), "hole_dy_mm": round(spec.offset[1] * 1e3, 3),
        "hole_tilt_deg": round(float(np.degrees(np.hypot(*spec.offset[3:5]))), 3),
        "approach_tolerance_mm": round(spec.tolerance * 1e3, 3),
        "approach_error_mm": round(float(np.hypot(*spec.approach_error[:2])) * 1e3, 3),
        "approach_tilt_deg": round(float(np.degrees(np.hypot(*spec.approach_error[2:]))), 3),
        "disengage_time_s": round(disengaged[0].duration_s, 3) if disengaged else float("nan"),
        "operator_effort_n": round(float(np.mean(f_ope)), 3) if f_ope else float("nan"),
        "power_violations": int(violations),
        "joint_speed_share_max": joint_speed_share(truth),
        "fc_force_error_pct": fc_force_error_pct(status),
        "reason": outcome.reason,
        "_series": status, "_truth": truth,
    }
