// The compiled controller step: QPController.step of services/controller/controller.py (the fused
// backend) in C++, with the same inputs, outputs and state. One call per control period:
// model update -> weights (the law's "off" made off, the safe blend, eq. 8 in L) -> the fused task
// terms of QP 24a and 24b -> the QPs within their limits -> the torque law of eq. 4-7.
// Every buffer is a member of fixed size: a step allocates nothing (PIQP allocates only when it
// sets a solver up, after a failed solve, as the Python does).
#pragma once

#include <array>
#include <chrono>
#include <string>

#include "box_qp.hpp"
#include "contact_force.hpp"
#include "limits.hpp"
#include "model.hpp"
#include "weights.hpp"

namespace a3cqp {

// The parameters of the step. The configuration (services/controller/config.py) is their one
// source: services/controller/compiled.py's step_params sets every field from it, so none has a
// default of its own here.
struct StepParams {
  std::string urdf_path, tcp_frame, tool_frame;
  Eigen::VectorXd armature;
  double dt = 0.0, lambda_damping = 0.0;
  Vec7 tau_max = Vec7::Zero(), dq_max = Vec7::Zero(), ddq_max = Vec7::Zero();
  Vec7 fallback_damping = Vec7::Zero(), q_posture = Vec7::Zero();
  double q_margin = 0.0;
  double kp = 0.0, ktheta = 0.0, kq = 0.0, epsilon = 0.0, posture_weight = 0.0;
  double tikhonov_qdd = 0.0, off_level = 0.0, safe_blend_tau = 0.0;
  double cp = 0.0, cv = 0.0, qstar_max_dev = 0.0;
  double lambda_d_lin = 0.0, lambda_d_rot = 0.0, cd_lin = 0.0, cd_rot = 0.0;
  bool ac_consistent = true;  // ac_form "consistent" (else the printed eq. 18)
  Vec6 f_max = Vec6::Zero();
  bool friction_cone = false;
  double mu = 0.0;
  ContactForceParams fc;
  double tcp_speed_limit = 0.0, tcp_brake_acc = 0.0;  // tcp_speed_share * tcp_speed_max
  double power_tol = 0.0;
  int qp_max_iter = 0, qp_active_set_iter = 0;
  double qp_eps_abs = 0.0, qp_eps_rel = 0.0;
};

// What one step produced (StepResult's fields, in the step's own buffers).
struct StepOutput {
  Vec7 tau, qdd_star;
  Vec6 f_star, e_x_L, f_env_L, f_ope_L, xdot_L, f_d_L, f_ctc;
  Mat63 weights_L;
  Eigen::Matrix<double, 3, 6> weights_W_diag;  // rows w1, w2, w3: the diagonals of eq. 8 in W
  std::array<int, 6> dominant{};
  double power = 0.0, solve_us_a = 0.0, solve_us_b = 0.0, safe_share = 1.0;
  double step_us = 0.0;  // the step's own wall time in C++ (without its caller's)
  int status_a = 0, status_b = 0;
  bool fallback = false, torque_saturated = false, accel_clipped = false, speed_limited = false;
};

// The step's own vectors the tasks read (for the tests that compare them task by task).
struct TaskInputs {
  Vec6 e_x, f_ext, f_env_L, f_ctc_L;  // eq. 10's error, J^{T+} tau_ext (W), the sensed wrench, FC's target (L)
  Vec7 qdd_d;                         // eq. 23
};

class Controller {
 public:
  explicit Controller(const StepParams& p);

  // A new target x_d (W): position and unit quaternion (x, y, z, w), normalized here.
  void set_target(const Vec3& p_d, const Eigen::Vector4d& quat_xyzw);
  // A new output of the agents (weights^L rows on the simplex, f_d^L >= 0).
  void set_agent_output(const Mat63& weights_L, const Vec6& f_d_L);
  // One control period. ``agent`` false: no agents' output yet (the safe weights blend in);
  // ``fresh`` false: it is stale. ``f_env_in_sensor``: f_env is the raw F/T reading in the sensor
  // frame, else the environment's wrench on the tool in W at the tcp.
  void step(const Vec7& q, const Vec7& dq, const Vec7& tau_ext, const Vec6& f_env, bool agent, bool fresh,
            bool f_env_in_sensor);
  // Forget the integrated references, the target and the blend (counters are kept).
  void reset();
  // The last step's vectors that the tasks read.
  TaskInputs task_inputs() const { return {e_x_, f_ext_, f_env_L_, fc_.f_ctc_L, qdd_d_}; }

  RobotModel model;
  StepOutput out;
  int fallbacks = 0, power_violations = 0, torque_projections = 0, speed_limits = 0;
  // this step's QP terms and the box of QP 24a (for the tests that compare them task by task)
  BoxQP<N, 0> qp_a;
  BoxQP<6, 0> qp_b_free;
  BoxQP<6, 4> qp_b_cone;
  Vec7 lb_a, ub_a;

 private:
  void weights(bool agent, bool fresh);
  void set_weights(const Mat63& w);
  void vectors(const Vec6& f_env, bool f_env_in_sensor);
  void assemble_a();
  void assemble_b(const Vec6& f_d_L);
  bool solve_b();
  void command(bool solved);
  void torque(const Vec7& qdd_star, const Vec6& f_star, const Vec6& f_ope);

  static Vec6 rotate_in(const Mat3& R, const Vec6& v);   // v^L = D^T v (eq. 2)
  static Vec6 rotate_out(const Mat3& R, const Vec6& vL);  // v = D v^L

  StepParams p_;
  JointAccelerationLimit joint_limit_;
  FrictionCone cone_;
  ToolSpeedLimit speed_limit_;
  ContactForce fc_;
  WeightBlender blender_;
  TorqueLimitQP<N> qp_tau_;
  TorqueLimitQP<N + 1> qp_speed_;
  bool qp_b_used_cone_ = false;
  bool wrench_box_set_ = false;
  bool joint_box_evaluated_ = false;
  // the tasks' gains and targets
  Vec6 kp_, kv_, lambda_d_inv_, cd_;
  Vec7 q_d_;
  double kdq_;
  Vec3 p_d_;
  Mat3 R_d_;
  bool have_xd_ = false;
  bool new_target_ = false;
  Vec3 pending_p_;
  Mat3 pending_R_;
  Mat63 w_active_ = safe_weights();
  Vec6 fd_active_ = Vec6::Zero();
  // the weights' parts (set_weights)
  Vec6 w1_, w2_, w3_;
  // the step's vectors, in W and in L
  Vec7 tau_ext_;
  Vec6 e_x_, f_ext_, f_env_W_;
  Vec6 e_x_L_, xdot_L_, jdqd_L_, j_qdd_d_L_, f_ext_L_, f_env_L_;
  Mat67 J_L_;
  Vec7 qdd_d_;
  Vec6 f_adm_, f_ctc_, na_;
  // the torque law's reference state of eq. 6-7
  Vec7 q_star_, dq_star_;
  bool have_ref_ = false;
};

}  // namespace a3cqp
