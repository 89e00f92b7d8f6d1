"""The simulated world: a torque-controlled Panda with F/T sensor and tool, in one PyBullet client.

Conventions (the node and the controller rely on them):

* World frame W = robot base frame, z up.  ``dt`` = ``clock.dt`` (1 kHz).
* ``step(tau)``: ``tau`` is clamped to ``robot.tau_max`` and applied for one step, plus a small
  viscous joint friction ``-sim.physics.joint_damping * dq`` (physics, not part of the command).
* ``joint_state() -> (q, dq, tau_ext)``: ``tau_ext`` = torque exerted on the joints by contacts and
  the operator (see :mod:`services.sim.sensors`); ``f_ext = J^{T+} tau_ext``.
* ``ft_wrench()``: (Fx, Fy, Fz, Mx, My, Mz) exerted BY THE ENVIRONMENT ON THE TOOL, in the sensor
  frame (= the URDF ``tool`` link frame: origin on the sensor's tool face, z along the tool, pointing
  out of the flange), moment about that origin.  Pressing the tool tip down on the table with a force
  F reads Fz = -F (the table pushes the tool back, towards the flange).
* ``apply_operator_wrench(w)``: force (3) and moment (3) in W, exerted on ``panda_link7`` at its centre
  of mass (0.08 m along the link-7 z axis from the joint-7 frame, 27 mm above the flange); it enters
  ``tau_ext`` and never the F/T reading.

Cost (benchmarks/sim_step.py): the joint state is read once per step (one ``getJointStates``, shared
by the joint friction of the next step); the sensing (one contact query, none in the empty scene, and
one frame and one Jacobian per touched link) is computed once per step, on the first getter;
``readings()`` hands all of it over as lists, without arrays; the tool contact list (truth,
tool_contacts) and the static scene poses/shapes are built only when asked for.  Bullet's
``contactBreakingThreshold`` (``sim.physics.contact_breaking_threshold``) is global to the process: every
SimWorld sets it at reset, so worlds in one process must share that value.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from services.common.robot_description import TCP_LINK, TOOL_LINK
from services.sim import scenes, sensors, truth
from services.sim.sensors import OPERATOR_LINK, OPERATOR_POINT

N_ARM = 7
ARM_JOINTS = list(range(N_ARM))
_ZEROS = [0.0] * N_ARM
_NO_WRENCH = np.zeros(6)
_NO_WRENCH.flags.writeable = False


def validate_torque(tau, n: int = N_ARM) -> np.ndarray:
    """The torque command as a float array of length ``n``, or ValueError saying what is wrong."""
    try:
        arr = np.asarray(tau, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"torque command is not numeric: {exc}") from None
    if arr.shape != (n,):
        raise ValueError(f"torque command must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"torque command has non-finite values: {arr.tolist()}")
    return arr


class SimWorld:
    """A Panda world in its own ``pybullet`` DIRECT client; several can coexist in one process."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.scfg = cfg.sim
        self.dt = float(cfg.clock.dt)
        self.tau_max = np.asarray(cfg.robot.tau_max, dtype=float)
        self._dq_max = np.asarray(cfg.robot.dq_max, dtype=float)
        self._neg_tau_max = -self.tau_max
        self._joint_damping = float(cfg.sim.physics.joint_damping)
        self.q_ready = list(cfg.robot.q_ready)
        self.cid = p.connect(p.DIRECT)
        self._urdf = scenes.sim_urdf_path(cfg.robot, self.scfg.physics.tool_sides)
        self.scene_name = None
        self.seed = None
        self.step_count = 0
        self.robot = None
        self._cache_step = self._joints_step = -1

    # ------------------------------------------------------------------ life cycle
    def close(self) -> None:
        if self.cid is not None and p.isConnected(self.cid):
            p.disconnect(self.cid)
        self.cid = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    @property
    def sim_time(self) -> float:
        return self.step_count * self.dt

    def reset(self, scene: str, seed: int, hole_offset: tuple | None = None) -> None:
        """Rebuild the world from scratch (bit-for-bit repeatable): robot at rest at ``q_ready``."""
        if scene not in scenes.SCENES:
            raise ValueError(f"unknown scene {scene!r}; known: {list(scenes.SCENES)}")
        cid = self.cid
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        phys = self.scfg.physics
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0, deterministicOverlappingPairs=1,
                                    numSolverIterations=phys.solver_iterations,
                                    contactBreakingThreshold=phys.contact_breaking_threshold,
                                    physicsClientId=cid)
        self.scene_name, self.seed, self.step_count = scene, int(seed), 0
        rng = np.random.default_rng(int(seed))
        self._load_robot()
        self.scene = scenes.SceneBodies()
        self._scene_poses = self._scene_shapes = None
        if scene != "empty":
            scenes.build_table(cid, self.scfg, self.scene)
        if scene == "peg_in_hole":
            offset, quat = scenes.hole_perturbation(self.scfg.peg, rng, hole_offset)
            scenes.build_hole(cid, self.scfg, self.scene, offset, quat)
        elif scene == "polishing":
            scenes.build_plate(cid, self.scfg, self.scene)
        if self.scene.table is not None:  # the base stands on the table's edge: no contact there
            for link in (-1, 0):
                p.setCollisionFilterPair(self.robot, self.scene.table, link, -1, 0, physicsClientId=cid)
        self._op_wrench = _NO_WRENCH
        self._op_active = False
        self._applied_op = _NO_WRENCH
        self._op_steps = None
        self._cache_step = self._joints_step = -1
        for _ in range(self.scfg.settle_steps):
            self.step(self.brake_torque())
        self.step_count = 0
        self._cache_step = self._joints_step = -1

    def _load_robot(self) -> None:
        cid = self.cid
        self.robot = p.loadURDF(self._urdf, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                                physicsClientId=cid)
        self.n_links = p.getNumJoints(self.robot, physicsClientId=cid)
        names = {p.getJointInfo(self.robot, j, physicsClientId=cid)[12].decode(): j
                 for j in range(self.n_links)}
        self.tool_link, self.tcp_link = names[TOOL_LINK], names[TCP_LINK]
        assert self.tool_link != OPERATOR_LINK, "the F/T reading must not see the operator's wrench"
        p.changeDynamics(self.robot, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        for j in range(N_ARM):
            p.resetJointState(self.robot, j, self.q_ready[j], 0.0, physicsClientId=cid)
            p.changeDynamics(self.robot, j, jointDamping=0.0, physicsClientId=cid)
        p.setJointMotorControlArray(self.robot, list(range(N_ARM)), p.VELOCITY_CONTROL,
                                    forces=[0.0] * N_ARM, physicsClientId=cid)
        # Bullet multiplies the two bodies' friction coefficients: the tool has 1, so each scene
        # part's own coefficient is the tool-part friction
        p.changeDynamics(self.robot, self.tool_link, lateralFriction=1.0,
                         contactProcessingThreshold=self.scfg.physics.contact_threshold, physicsClientId=cid)

    # ------------------------------------------------------------------ commands
    def step(self, tau) -> None:
        """Apply ``tau`` (clamped to the torque limits) for one ``dt`` and step the physics."""
        tau = np.minimum(np.maximum(validate_torque(tau), self._neg_tau_max), self.tau_max)
        damping = self._joint_damping
        applied = [t - damping * v for t, v in zip(tau.tolist(), self._joint_lists()[1], strict=True)]
        cid = self.cid
        p.setJointMotorControlArray(self.robot, ARM_JOINTS, p.TORQUE_CONTROL, forces=applied,
                                    physicsClientId=cid)
        if self._op_steps is None or self._op_steps > 0:
            if self._op_active:
                point = self.operator_point()
                p.applyExternalForce(self.robot, OPERATOR_LINK, self._op_wrench[:3].tolist(), point.tolist(),
                                     p.WORLD_FRAME, physicsClientId=cid)
                p.applyExternalTorque(self.robot, OPERATOR_LINK, self._op_wrench[3:].tolist(), p.WORLD_FRAME,
                                      physicsClientId=cid)
            self._applied_op = self._op_wrench
            if self._op_steps is not None:
                self._op_steps -= 1
        else:
            self._applied_op = _NO_WRENCH
        p.stepSimulation(physicsClientId=cid)
        self.step_count += 1

    def operator_point(self) -> np.ndarray:
        """Where the operator's force acts now (W): panda_link7's centre of mass, 27 mm above the flange."""
        origin, rot = sensors.link_frame(self.cid, self.robot, OPERATOR_LINK)
        return origin + rot @ OPERATOR_POINT

    def apply_operator_wrench(self, wrench_world6, duration_steps: int | None = None) -> None:
        """Operator's hand on ``panda_link7``: held for ``duration_steps`` steps, or until replaced."""
        w = np.asarray(wrench_world6, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ValueError(f"operator wrench must be 6 finite numbers, got {wrench_world6!r}")
        if duration_steps is not None and int(duration_steps) < 0:
            raise ValueError("duration_steps must be >= 0")
        self._op_active = bool(w.any())
        self._op_wrench = w.copy() if self._op_active else _NO_WRENCH
        self._op_steps = None if duration_steps is None else int(duration_steps)

    def brake_torque(self) -> np.ndarray:
        """Gravity compensation plus joint damping, from the sim's own model (for a missing controller)."""
        q, dq = self._joints()
        tau = self.gravity_torque(q) - self.scfg.physics.brake_damping * dq
        return np.clip(tau, -self.tau_max, self.tau_max)

    def gravity_torque(self, q=None) -> np.ndarray:
        """g(q) of the robot with its sensor and tool (PyBullet's inverse dynamics at rest)."""
        if q is None:
            q, _ = self._joints()
        ql = [float(v) for v in q]
        tau = p.calculateInverseDynamics(self.robot, ql, _ZEROS, _ZEROS, physicsClientId=self.cid)
        return np.asarray(tau)

    # ------------------------------------------------------------------ sensing
    def _joints(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, dq) now as arrays, not to be modified (made on demand from the lists)."""
        ql, dql = self._joint_lists()
        if self._q is None:
            self._q, self._dq = np.array(ql), np.array(dql)
        return self._q, self._dq

    def _joint_lists(self) -> tuple[list[float], list[float]]:
        """(q, dq) now as lists of floats, read once per step (only ``step`` and ``reset`` move the
        joints)."""
        if self._joints_step != self.step_count:
            states = p.getJointStates(self.robot, ARM_JOINTS, physicsClientId=self.cid)
            self._ql = [s[0] for s in states]
            self._dql = [s[1] for s in states]
            self._q = self._dq = None
            self._joints_step = self.step_count
        return self._ql, self._dql

    def _sense(self) -> None:
        """The F/T reading and tau_ext of the last step (:mod:`services.sim.sensors`), computed once per
        step: one contact query and, per touched link (usually the tool alone), one frame and one
        Jacobian."""
        if self._cache_step == self.step_count:
            return
        self._cache_step = self.step_count
        cid, robot = self.cid, self.robot
        # the robot alone (the empty scene) touches nothing: it is loaded without self-collision
        self._cps = cps = p.getContactPoints(bodyA=robot, physicsClientId=cid) if self.scene.names else ()
        self._tool_contacts = None          # built by tool_contacts()/truth() when asked for
        op = None if self._applied_op is _NO_WRENCH else self._applied_op
        self._ft = self._tau_ext = None     # None: zeros (nothing acts)
        if cps or op is not None:
            q = self._joint_lists()[0]
            self._ft, self._tau_ext = sensors.sense(cid, robot, cps, q, self.tool_link, op)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, tau_ext), each (7,), copies."""
        self._sense()
        ql, dql = self._joint_lists()
        tau = self._tau_ext
        return np.array(ql), np.array(dql), np.zeros(N_ARM) if tau is None else np.array(tau)

    def ft_wrench(self) -> np.ndarray:
        """F/T sensor reading (6): force and moment on the tool, sensor frame (see module doc)."""
        self._sense()
        return np.zeros(6) if self._ft is None else np.array(self._ft)

    def readings(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """(q, dq, tau_ext, F/T): ``joint_state()`` and ``ft_wrench()`` as lists of floats (what the node
        publishes), copies."""
        self._sense()
        ql, dql = self._joint_lists()
        tau, ft = self._tau_ext, self._ft
        return (list(ql), list(dql), [0.0] * N_ARM if tau is None else list(tau),
                [0.0] * 6 if ft is None else list(ft))

    def tool_contacts(self) -> list[tuple[np.ndarray, np.ndarray, str]]:
        """(point W, force on the tool W, name of the other body) of the last step."""
        names = self.scene.names
        return [(pos, f, names.get(other, str(other))) for pos, f, other in self._tool_contact_list()]

    def _tool_contact_list(self) -> list[tuple[np.ndarray, np.ndarray, int]]:
        self._sense()
        if self._tool_contacts is None:
            robot, tool = self.robot, self.tool_link
            self._tool_contacts = []
            for c in self._cps:
                if sensors.link_of(c, robot) == tool:
                    pos, force, other = sensors.point_force(c, robot)
                    self._tool_contacts.append((np.array(pos), np.array(force), other))
        return self._tool_contacts

    # ------------------------------------------------------------------ poses and truth
    def link_pose(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        s = p.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.cid)
        return np.asarray(s[4]), np.asarray(s[5])

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tool tip (``tcp`` link frame) position and quaternion xyzw in W."""
        return self.link_pose(self.tcp_link)

    def hole_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Bore mouth centre and the block's quaternion (bore axis = its z, out of the bore)."""
        hole = self.scene.hole
        return None if hole is None else (hole.mouth.copy(), np.asarray(hole.quat))

    def plate_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Centre of the plate's top face and its quaternion."""
        if self.scene.plate is None:
            return None
        pos, quat = p.getBasePositionAndOrientation(self.scene.plate, physicsClientId=self.cid)
        return np.array([pos[0], pos[1], self.scene.plate_top]), np.asarray(quat)

    def scene_poses(self) -> list[tuple[str, tuple, tuple]]:
        """(name, position, quaternion xyzw) of every static scene body (box centres)."""
        if self._scene_poses is None:       # static bodies: read once per reset
            cid, poses = self.cid, []
            for body, name in self.scene.names.items():
                pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
                poses.append((name, tuple(pos), tuple(quat)))
            self._scene_poses = poses
        return list(self._scene_poses)

    def scene_shapes(self) -> dict[str, tuple]:
        """name -> ("box", half extents) of the static scene bodies (for a viewer)."""
        if self._scene_shapes is None:
            self._scene_shapes = {}
            for body, name in self.scene.names.items():
                data = p.getCollisionShapeData(body, -1, physicsClientId=self.cid)[0]
                self._scene_shapes[name] = ("box", tuple(0.5 * v for v in data[3]))
        return dict(self._scene_shapes)

    def truth(self) -> dict:
        """Ground truth for evaluation only (the controller must not read it)."""
        contacts = self._tool_contact_list()
        tip, quat = self.tcp_pose()
        dq = self._joints()[1]
        out = {"step": self.step_count, "sim_time": self.sim_time, "scene": self.scene_name,
               "seed": self.seed, "tcp_pos": tip, "tcp_quat": quat,
               "joint_speed_share": float(np.max(np.abs(dq) / self._dq_max))}
        if self.scene.hole is not None:
            out.update(truth.peg_truth(tip, quat, self.scene.hole, contacts, self.scene))
        if self.scene.plate is not None:
            out.update(truth.plate_truth(tip, self.scene, contacts))
        return out

    def tool_tilt_deg(self) -> float:
        """Angle between the tool axis and -z of W (0 = pointing straight down)."""
        _, quat = self.tcp_pose()
        z = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
        return math.degrees(math.acos(max(-1.0, min(1.0, -z[2]))))
