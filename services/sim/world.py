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
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from services.common.robot_description import TCP_LINK, TOOL_LINK
from services.sim import scenes, sensors, truth

OPERATOR_LINK = 6      # panda_link7, above the F/T sensor
OPERATOR_POINT = np.array([0.0, 0.0, 0.08])   # in panda_link7's frame: its centre of mass
N_ARM = 7


def validate_torque(tau, n: int = N_ARM) -> np.ndarray:
    """The torque command as a float array of length ``n``, or ValueError saying what is wrong."""
    try:
        arr = np.asarray(tau, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"torque command is not numeric: {exc}") from None
    if arr.shape != (n,):
        raise ValueError(f"torque command must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"torque command has non-finite values: {arr.tolist()}")
    return arr


class SimWorld:
    """A Panda world in its own ``pybullet`` DIRECT client; several can coexist in one process."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.scfg = cfg.sim
        self.dt = float(cfg.clock.dt)
        self.tau_max = np.asarray(cfg.robot.tau_max, dtype=float)
        self.q_ready = list(cfg.robot.q_ready)
        self.cid = p.connect(p.DIRECT)
        self._urdf = scenes.sim_urdf_path(cfg.robot, self.scfg.physics.tool_sides)
        self.scene_name = None
        self.seed = None
        self.step_count = 0
        self.robot = None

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
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0, deterministicOverlappingPairs=1,
                                    numSolverIterations=self.scfg.physics.solver_iterations,
                                    physicsClientId=cid)
        self.scene_name, self.seed, self.step_count = scene, int(seed), 0
        rng = np.random.default_rng(int(seed))
        self._load_robot()
        self.scene = scenes.SceneBodies()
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
        self._op_wrench = np.zeros(6)
        self._applied_op = np.zeros(6)
        self._op_steps = None
        self._cache_step = -1
        for _ in range(self.scfg.settle_steps):
            self.step(self.brake_torque())
        self.step_count = 0
        self._cache_step = -1

    def _load_robot(self) -> None:
        cid = self.cid
        self.robot = p.loadURDF(self._urdf, useFixedBase=True, flags=p.URDF_USE_INERTIA_FROM_FILE,
                                physicsClientId=cid)
        self.n_links = p.getNumJoints(self.robot, physicsClientId=cid)
        names = {p.getJointInfo(self.robot, j, physicsClientId=cid)[12].decode(): j
                 for j in range(self.n_links)}
        self.tool_link, self.tcp_link = names[TOOL_LINK], names[TCP_LINK]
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
        tau = np.clip(validate_torque(tau), -self.tau_max, self.tau_max)
        _, dq = self._joints()
        applied = tau - self.scfg.physics.joint_damping * dq
        cid = self.cid
        p.setJointMotorControlArray(self.robot, list(range(N_ARM)), p.TORQUE_CONTROL,
                                    forces=applied.tolist(), physicsClientId=cid)
        if self._op_steps is None or self._op_steps > 0:
            if np.any(self._op_wrench):
                point = self.operator_point()
                p.applyExternalForce(self.robot, OPERATOR_LINK, self._op_wrench[:3].tolist(), point.tolist(),
                                     p.WORLD_FRAME, physicsClientId=cid)
                p.applyExternalTorque(self.robot, OPERATOR_LINK, self._op_wrench[3:].tolist(), p.WORLD_FRAME,
                                      physicsClientId=cid)
            self._applied_op = self._op_wrench.copy()
            if self._op_steps is not None:
                self._op_steps -= 1
        else:
            self._applied_op = np.zeros(6)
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
        self._op_wrench = w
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
        zeros = [0.0] * N_ARM
        return np.asarray(p.calculateInverseDynamics(self.robot, ql, zeros, zeros, physicsClientId=self.cid))

    # ------------------------------------------------------------------ sensing
    def _joints(self) -> tuple[np.ndarray, np.ndarray]:
        states = p.getJointStates(self.robot, range(N_ARM), physicsClientId=self.cid)
        q = np.fromiter((s[0] for s in states), float, N_ARM)
        dq = np.fromiter((s[1] for s in states), float, N_ARM)
        return q, dq

    def _sense(self) -> None:
        """Contact wrenches of the last step, computed once per step."""
        if self._cache_step == self.step_count:
            return
        cid, robot = self.cid, self.robot
        q, dq = self._joints()
        links, others, pos, forces = sensors.contact_forces(cid, robot)
        wrenches = {}
        for link in np.unique(links).tolist():
            sel = links == link
            origin = sensors.link_frame(cid, robot, link)[0]
            wrenches[link] = sensors.wrench_about(pos[sel], forces[sel], origin)
        tool = links == self.tool_link
        op = self._applied_op
        if np.any(op):
            f, m = wrenches.get(OPERATOR_LINK, (np.zeros(3), np.zeros(3)))
            origin, _ = sensors.link_frame(cid, robot, OPERATOR_LINK)
            arm = self.operator_point() - origin
            wrenches[OPERATOR_LINK] = (f + op[:3], m + op[3:] + np.cross(arm, op[:3]))
        tau_ext = sensors.joint_torques_from_wrenches(cid, robot, q.tolist(), wrenches) if wrenches \
            else np.zeros(N_ARM)
        self._ft = np.zeros(6)
        if tool.any():
            frame, orn = p.getLinkState(robot, self.tool_link, computeForwardKinematics=True,
                                        physicsClientId=cid)[4:6]
            rot = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            f, m = sensors.wrench_about(pos[tool], forces[tool], np.asarray(frame))
            self._ft = np.concatenate((rot.T @ f, rot.T @ m))
        self._q, self._dq, self._tau_ext = q, dq, tau_ext
        self._tool_contacts = [(pos[i], forces[i], int(others[i])) for i in np.flatnonzero(tool)]
        self._cache_step = self.step_count

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, dq, tau_ext), each (7,), copies."""
        self._sense()
        return self._q.copy(), self._dq.copy(), self._tau_ext.copy()

    def ft_wrench(self) -> np.ndarray:
        """F/T sensor reading (6): force and moment on the tool, sensor frame (see module doc)."""
        self._sense()
        return self._ft.copy()

    def tool_contacts(self) -> list[tuple[np.ndarray, np.ndarray, str]]:
        """(point W, force on the tool W, name of the other body) of the last step."""
        self._sense()
        return [(pos, f, self.scene.names.get(other, str(other))) for pos, f, other in self._tool_contacts]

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
        out = []
        for body, name in self.scene.names.items():
            pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=self.cid)
            out.append((name, tuple(pos), tuple(quat)))
        return out

    def scene_shapes(self) -> dict[str, tuple]:
        """name -> ("box", half extents) of the static scene bodies (for a viewer)."""
        out = {}
        for body, name in self.scene.names.items():
            data = p.getCollisionShapeData(body, -1, physicsClientId=self.cid)[0]
            out[name] = ("box", tuple(0.5 * v for v in data[3]))
        return out

    def truth(self) -> dict:
        """Ground truth for evaluation only (the controller must not read it)."""
        self._sense()
        tip, quat = self.tcp_pose()
        out = {"step": self.step_count, "sim_time": self.sim_time, "scene": self.scene_name,
               "seed": self.seed, "tcp_pos": tip, "tcp_quat": quat}
        if self.scene.hole is not None:
            out.update(truth.peg_truth(tip, quat, self.scene.hole, self._tool_contacts, self.scene))
        if self.scene.plate is not None:
            out.update(truth.plate_truth(tip, self.scene, self._tool_contacts))
        return out

    def tool_tilt_deg(self) -> float:
        """Angle between the tool axis and -z of W (0 = pointing straight down)."""
        _, quat = self.tcp_pose()
        z = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)[:, 2]
        return math.degrees(math.acos(max(-1.0, min(1.0, -z[2]))))
