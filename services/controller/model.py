"""Robot model of the controller: Pinocchio on the one generated URDF (7 arm joints, frame ``tcp``).

Conventions:
- ``J`` is the 6x7 Jacobian of the ``tcp`` frame in LOCAL_WORLD_ALIGNED: twist ``[v; w]`` of the tool tip,
  expressed in W (paper: x, xdot "with respect to W").
- ``Jdqd`` = Jdot qdot, the classical acceleration of the tcp (W axes) at qdd = 0.
- ``B`` the joint inertia, ``nle`` = h + g of eq. 4, ``Lam`` the Cartesian inertia of eq. 12,
  ``JTpinv`` = Lambda J B^-1 the dynamically consistent pseudo-inverse of J^T (eq. 12, ref. [29]),
  ``BinvJT`` = B^-1 J^T.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

try:  # LAPACK's Cholesky solve directly: ~4x less overhead than numpy.linalg.inv for a 6x6
    from scipy.linalg.lapack import dposv as _dposv
except ImportError:  # pragma: no cover - scipy is optional
    _dposv = None

from services.common.robot_description import TCP_LINK, TOOL_LINK, urdf_path

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def build_model(robot_cfg) -> pin.Model:
    """Pinocchio model of the generated URDF (gripperless arm + F/T sensor + tool + tcp)."""
    model = pin.buildModelFromUrdf(urdf_path(robot_cfg))
    if model.nq != robot_cfg.n_joints:
        raise ValueError(f"expected {robot_cfg.n_joints} joints, the URDF has nq={model.nq}")
    if len(robot_cfg.armature):
        model.armature[:] = robot_cfg.armature  # crba adds it to B's diagonal
    return model


def pose_error(p_d: np.ndarray, R_d: np.ndarray, p: np.ndarray, R: np.ndarray,
               out: np.ndarray | None = None, work: np.ndarray | None = None) -> np.ndarray:
    """e_x = x_d (-) x of eq. 10 in W: [p_d - p; log3(R_d R^T)] (rotation error: a world rotation vector).
    ``out`` (6) and ``work`` (3x3, for R_d R^T): buffers to compute into."""
    out = np.empty(6) if out is None else out
    np.subtract(p_d, p, out=out[:3])
    out[3:] = pin.log3(np.dot(R_d, R.T, out=work))
    return out


def quat_xyzw_to_rot(quat: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w) (Pinocchio's order)."""
    return pin.Quaternion(np.asarray(quat, dtype=float)).normalized().toRotationMatrix()


class RobotModel:
    """Model update for one state (q, dq): everything the tasks, QPs and torque law read."""

    def __init__(self, robot_cfg, lambda_damping: float = 1e-8):
        self.model = build_model(robot_cfg)
        self.data = self.model.createData()
        self.nv = self.model.nv
        self.tcp_id = self.model.getFrameId(TCP_LINK)
        self.tool_id = self.model.getFrameId(TOOL_LINK)
        self.q_min = self.model.lowerPositionLimit.copy()
        self.q_max = self.model.upperPositionLimit.copy()
        self.lambda_damping = lambda_damping
        self._eye6 = np.eye(6) * lambda_damping
        n = self.nv
        self._rhs = np.zeros((6, 6 + n), order="F")  # [I | J B^-1]: one solve gives Lambda and J^{T+}
        self._rhs[:, :6] = np.eye(6)
        self._lam_inv = np.zeros((6, 6))
        self.Lam_inv = self._lam_inv  # Lambda^-1 = J B^-1 J^T (+ lambda_damping I)
        self.sensor_to_local = self._sensor_map()
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        # views of Pinocchio's data, made once (they follow every update; read them, never keep them):
        # tcp pose, position and rotation (data.oMf), R^T, B = data.M, h + g = data.nle
        pin.updateFramePlacements(self.model, self.data)
        self.oMf = oMf = self.data.oMf[self.tcp_id]  # the tcp pose (SE3), a reference into data
        self.p = oMf.translation
        self.R = oMf.rotation
        self.Rt = self.R.T
        self.B = self.data.M
        self.nle = self.data.nle
        self.J = np.zeros((6, n))
        self.Jdqd = np.zeros(6)
        self.xdot = np.zeros(6)
        self.xdot_out = None  # a (6,) buffer to write xdot into (else a new array every update)
        self.BinvJT = np.zeros((n, 6))
        self.Lam = np.zeros((6, 6))
        self.JTpinv = np.zeros((6, n))

    def _sensor_map(self) -> np.ndarray | None:
        """The constant 6x6 map of an F/T reading in the sensor frame S (``tool`` link) to the same wrench
        in L at the tcp, when S and the tcp ride on the same joint: with T_R_S, T_p_S of S in the tcp frame,
        f^L = T_R_S f_S,  m^L = T_R_S m_S + T_p_S x (T_R_S f_S)  (= D^T of :func:`sensor_wrench_to_world`).
        None when the two frames move relative to each other."""
        f_tcp, f_tool = self.model.frames[self.tcp_id], self.model.frames[self.tool_id]
        if f_tcp.parentJoint != f_tool.parentJoint:
            return None
        T = f_tcp.placement.inverse() * f_tool.placement
        Rts, p = T.rotation, T.translation
        skew = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
        A = np.zeros((6, 6))
        A[:3, :3] = Rts
        A[3:, 3:] = Rts
        A[3:, :3] = skew @ Rts
        return A

    def update(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Recompute all terms at (q, dq) [rad, rad/s] in one Pinocchio pass (computeAllTerms).
        p, R, Rt, B, nle are views of Pinocchio's data (updated in place); the other arrays are rebound
        (not copied into) every update: read them all from the model each step."""
        model, data = self.model, self.data
        self.q = q = np.asarray(q, dtype=float)
        self.dq = dq = np.asarray(dq, dtype=float)
        pin.computeAllTerms(model, data, q, dq)  # FK, crba, nle, joint Jacobians, g
        pin.updateFramePlacement(model, data, self.tcp_id)  # into data.oMf: self.p, self.R
        self.J = J = pin.getFrameJacobian(model, data, self.tcp_id, LWA)
        # computeAllTerms leaves data.a = bias accelerations (qdd = 0): their frame value is Jdot qdot.
        self.Jdqd = pin.getFrameClassicalAcceleration(model, data, self.tcp_id, LWA).vector
        if self.xdot_out is None:
            self.xdot = J @ dq
        else:  # into the caller's buffer (the controller's vector stack)
            self.xdot = self.xdot_out
            np.dot(J, dq, out=self.xdot)
        # B = data.M: Pinocchio 4 fills both triangles (checked in tests)
        # B^-1 J^T by one Cholesky solve (no explicit B^-1), then Lambda^-1 = J B^-1 J^T (eq. 12)
        info = 1
        if _dposv is not None:
            _, BinvJT, info = _dposv(self.B, J.T)
        if info != 0:
            BinvJT = np.linalg.solve(self.B, J.T)
        self.BinvJT = BinvJT
        JBinv = BinvJT.T
        self._rhs[:, 6:] = JBinv
        Lam_inv = self.Lam_inv = self._lam_inv  # the same buffer every update
        np.dot(J, BinvJT, out=Lam_inv)
        Lam_inv += self._eye6
        info = 1
        if _dposv is not None:  # Lam_inv symmetric: its .T is the F-ordered view LAPACK takes as is
            _, x, info = _dposv(Lam_inv.T, self._rhs)
        if info == 0:
            self.Lam = x[:, :6]
            self.JTpinv = x[:, 6:]
        else:  # no scipy, or not positive definite (numerically): plain inverse
            self.Lam = np.linalg.pinv(Lam_inv)
            self.JTpinv = self.Lam @ JBinv

    def solve_inertia(self, v: np.ndarray) -> np.ndarray:
        """B^-1 v at the last update (a Cholesky solve, no explicit inverse)."""
        if _dposv is not None:
            _, x, info = _dposv(self.B, v)
            if info == 0:
                return x
        return np.linalg.solve(self.B, v)

    @property
    def Binv(self) -> np.ndarray:
        """B^-1 at the last update (not on the hot path: the controller uses B^-1 J^T)."""
        return pin.computeMinverse(self.model, self.data, self.q).copy()

    def gravity(self) -> np.ndarray:
        """g(q) of eq. 4 at the last update (computeAllTerms stores it)."""
        return self.data.g.copy()

    def tool_pose(self) -> pin.SE3:
        """Pose in W of the ``tool`` link frame (= the F/T sensor frame at tool_joint), last update."""
        return pin.updateFramePlacement(self.model, self.data, self.tool_id).copy()


def sensor_wrench_to_world(wrench_S: np.ndarray, R_WS: np.ndarray, p_WS: np.ndarray,
                           p_ref: np.ndarray) -> np.ndarray:
    """Rotate an F/T wrench [f; m] measured in the sensor frame S (the URDF ``tool`` link frame, origin at
    ``tool_joint``) to W axes, and move its moment from the sensor origin p_WS to the point p_ref (the tcp):
    f_W = R f_S;  m_W(ref) = R m_S + (p_WS - p_ref) x f_W.  The sign is kept: what the sensor reports as the
    wrench on the tool stays the wrench on the tool.
    """
    f = R_WS @ wrench_S[:3]
    m = R_WS @ wrench_S[3:] + np.cross(p_WS - p_ref, f)
    return np.concatenate((f, m))
