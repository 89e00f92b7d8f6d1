// The robot model of the compiled step: one Pinocchio pass per control period and the operational-
// space terms every later stage reads (mirrors services/controller/model.py, RobotModel).
//
// Conventions: J is the 6x7 Jacobian of the tcp frame in LOCAL_WORLD_ALIGNED (the tool tip's twist
// [v; w] in W axes); Jdqd = Jdot qdot at qdd = 0; B the joint inertia, nle = h + g of eq. 4;
// Lam = (J B^-1 J^T + lambda I)^-1 the Cartesian inertia of eq. 12; JTpinv = Lam J B^-1 the
// dynamically consistent pseudo-inverse of J^T; BinvJT = B^-1 J^T.
#pragma once

#include <memory>
#include <string>

#include "types.hpp"

namespace a3cqp {

class RobotModel {
 public:
  // The URDF the Python side generated, the armature added to B's diagonal (empty: none), the frames
  // of the tool tip and of the F/T sensor, and the damping of Lambda^-1.
  RobotModel(const std::string& urdf_path, const Eigen::VectorXd& armature, const std::string& tcp_frame,
             const std::string& tool_frame, double lambda_damping);
  ~RobotModel();
  RobotModel(const RobotModel&) = delete;
  RobotModel& operator=(const RobotModel&) = delete;

  // Every term below at (q, dq): computeAllTerms, the tcp frame, Lambda and J^{T+} by Cholesky.
  void update(const Vec7& q, const Vec7& dq);
  // B^-1 v at the last update (one Cholesky solve of B).
  Vec7 solve_inertia(const Vec7& v) const;
  // The F/T sensor frame's pose in W at the last update (the general sensor-to-tcp transform).
  void tool_pose(Mat3& R, Vec3& p) const;

  Vec7 q_min, q_max;
  Vec7 q, dq;
  Vec3 p;      // tcp position in W
  Mat3 R;      // tcp rotation W_R_L
  Mat67 J;     // tcp Jacobian, LOCAL_WORLD_ALIGNED
  Vec6 Jdqd;   // Jdot qdot
  Vec6 xdot;   // J dq
  Mat7 B;      // joint inertia (both triangles)
  Vec7 nle;    // h + g
  Vec7 g;      // g
  Mat76 BinvJT;
  Mat6 Lam_inv, Lam;
  Mat67 JTpinv;
  bool has_sensor_map = false;
  Mat6 sensor_to_local;  // an F/T reading in the sensor frame to L at the tcp (same link only)

 private:
  struct Pin;
  std::unique_ptr<Pin> pin_;
  double lambda_damping_;
  Eigen::LLT<Mat7, Eigen::Upper> chol_B_;
};

// e_x = x_d (-) x of eq. 10 in W: [p_d - p; log3(R_d R^T)].
Vec6 pose_error(const Vec3& p_d, const Mat3& R_d, const Vec3& p, const Mat3& R);

}  // namespace a3cqp
