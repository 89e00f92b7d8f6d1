#include "model.hpp"

#include <pinocchio/algorithm/compute-all-terms.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/parsers/urdf.hpp>
#include <pinocchio/spatial.hpp>

#include <Eigen/SVD>
#include <stdexcept>

namespace a3cqp {

struct RobotModel::Pin {
  pinocchio::Model model;
  pinocchio::Data data;
  pinocchio::FrameIndex tcp = 0, tool = 0;
  Eigen::VectorXd q, v;                 // Pinocchio's dynamic arguments (sized once)
  pinocchio::Data::Matrix6x J;          // 6 x nv, sized once
};

RobotModel::RobotModel(const std::string& urdf_path, const Eigen::VectorXd& armature,
                       const std::string& tcp_frame, const std::string& tool_frame, double lambda_damping)
    : pin_(std::make_unique<Pin>()), lambda_damping_(lambda_damping) {
  auto& m = pin_->model;
  pinocchio::urdf::buildModel(urdf_path, m);
  if (m.nq != N || m.nv != N) {
    throw std::invalid_argument("the compiled step is built for " + std::to_string(N) +
                                " joints, the URDF has nq=" + std::to_string(m.nq));
  }
  if (armature.size()) {
    if (armature.size() != N) throw std::invalid_argument("armature: expected 7 values");
    m.armature = armature;
  }
  if (!m.existFrame(tcp_frame) || !m.existFrame(tool_frame)) {
    throw std::invalid_argument("the URDF lacks the frame '" + tcp_frame + "' or '" + tool_frame + "'");
  }
  pin_->tcp = m.getFrameId(tcp_frame);
  pin_->tool = m.getFrameId(tool_frame);
  pin_->data = pinocchio::Data(m);
  pin_->q = Eigen::VectorXd::Zero(N);
  pin_->v = Eigen::VectorXd::Zero(N);
  pin_->J = pinocchio::Data::Matrix6x::Zero(6, N);
  q_min = m.lowerPositionLimit;
  q_max = m.upperPositionLimit;
  q.setZero();
  dq.setZero();
  // the constant map of an F/T reading in the sensor frame S to L at the tcp, when both ride on
  // one joint: f^L = T_R_S f_S, m^L = T_R_S m_S + T_p_S x (T_R_S f_S)
  const auto& f_tcp = m.frames[pin_->tcp];
  const auto& f_tool = m.frames[pin_->tool];
  sensor_to_local.setZero();
  has_sensor_map = f_tcp.parentJoint == f_tool.parentJoint;
  if (has_sensor_map) {
    const pinocchio::SE3 T = f_tcp.placement.inverse() * f_tool.placement;
    const Mat3 Rts = T.rotation();
    const Vec3 t = T.translation();
    Mat3 skew;
    skew << 0.0, -t(2), t(1), t(2), 0.0, -t(0), -t(1), t(0), 0.0;
    sensor_to_local.topLeftCorner<3, 3>() = Rts;
    sensor_to_local.bottomRightCorner<3, 3>() = Rts;
    sensor_to_local.bottomLeftCorner<3, 3>() = skew * Rts;
  }
  update(q, dq);
}

RobotModel::~RobotModel() = default;

void RobotModel::update(const Vec7& q_in, const Vec7& dq_in) {
  auto& m = pin_->model;
  auto& d = pin_->data;
  q = q_in;
  dq = dq_in;
  pin_->q = q;
  pin_->v = dq;
  pinocchio::computeAllTerms(m, d, pin_->q, pin_->v);  // FK, crba, nle, joint Jacobians, g
  pinocchio::updateFramePlacement(m, d, pin_->tcp);
  const auto& oMf = d.oMf[pin_->tcp];
  p = oMf.translation();
  R = oMf.rotation();
  pin_->J.setZero();
  pinocchio::getFrameJacobian(m, d, pin_->tcp, pinocchio::LOCAL_WORLD_ALIGNED, pin_->J);
  J = pin_->J;
  // computeAllTerms leaves data.a = the bias accelerations (qdd = 0): their frame value is Jdot qdot
  Jdqd = pinocchio::getFrameClassicalAcceleration(m, d, pin_->tcp, pinocchio::LOCAL_WORLD_ALIGNED).toVector();
  xdot.noalias() = J * dq;
  B = d.M;
  B.triangularView<Eigen::StrictlyLower>() = B.transpose();  // crba fills the upper triangle
  nle = d.nle;
  g = d.g;
  // B^-1 J^T by one Cholesky solve, then Lambda^-1 = J B^-1 J^T + lambda I (eq. 12)
  chol_B_.compute(B);
  if (chol_B_.info() == Eigen::Success) {
    BinvJT = chol_B_.solve(J.transpose());
  } else {
    BinvJT = B.fullPivLu().solve(J.transpose());
  }
  Lam_inv.noalias() = J * BinvJT;
  Lam_inv.diagonal().array() += lambda_damping_;
  // [Lambda | J^{T+}] = Lambda^-1 \ [I | J B^-1]
  Eigen::LLT<Mat6, Eigen::Upper> chol_L(Lam_inv);
  if (chol_L.info() == Eigen::Success) {
    Lam = chol_L.solve(Mat6::Identity());
    JTpinv = chol_L.solve(BinvJT.transpose());
  } else {  // not positive definite (numerically): the pseudo-inverse
    Eigen::JacobiSVD<Mat6> svd(Lam_inv, Eigen::ComputeFullU | Eigen::ComputeFullV);
    const double tol = 1e-15 * svd.singularValues()(0);  // numpy.linalg.pinv's cutoff
    Vec6 inv = svd.singularValues();
    for (int i = 0; i < 6; ++i) inv(i) = inv(i) > tol ? 1.0 / inv(i) : 0.0;
    Lam.noalias() = svd.matrixV() * inv.asDiagonal() * svd.matrixU().transpose();
    JTpinv.noalias() = Lam * BinvJT.transpose();
  }
}

Vec7 RobotModel::solve_inertia(const Vec7& v) const {
  if (chol_B_.info() == Eigen::Success) return chol_B_.solve(v);
  return B.fullPivLu().solve(v);
}

void RobotModel::tool_pose(Mat3& R_out, Vec3& p_out) const {
  pinocchio::updateFramePlacement(pin_->model, pin_->data, pin_->tool);
  const auto& oMf = pin_->data.oMf[pin_->tool];
  R_out = oMf.rotation();
  p_out = oMf.translation();
}

Vec6 pose_error(const Vec3& p_d, const Mat3& R_d, const Vec3& p, const Mat3& R) {
  Vec6 e;
  e.head<3>() = p_d - p;
  const Mat3 RdRt = R_d * R.transpose();
  e.tail<3>() = pinocchio::log3(RdRt);
  return e;
}

}  // namespace a3cqp
