#include "controller.hpp"

#include <cmath>

namespace a3cqp {

namespace {

Vec6 per_block(double lin, double rot) {
  Vec6 v;
  v << lin, lin, lin, rot, rot, rot;
  return v;
}

}  // namespace

Controller::Controller(const StepParams& p)
    : model(p.urdf_path, p.armature, p.tcp_frame, p.tool_frame, p.lambda_damping),
      qp_a(p.qp_max_iter, p.qp_eps_abs, p.qp_eps_rel, p.qp_active_set_iter),
      qp_b_free(p.qp_max_iter, p.qp_eps_abs, p.qp_eps_rel, p.qp_active_set_iter),
      qp_b_cone(p.qp_max_iter, p.qp_eps_abs, p.qp_eps_rel, p.qp_active_set_iter),
      p_(p),
      joint_limit_(model.q_min.array() + p.q_margin, model.q_max.array() - p.q_margin, p.dq_max, p.ddq_max, p.dt),
      cone_(p.mu),
      speed_limit_(p.tcp_speed_limit, p.tcp_brake_acc, p.dt),
      fc_(p.fc),
      blender_(p.dt, p.safe_blend_tau),
      qp_tau_(p.qp_max_iter, p.qp_eps_abs, p.qp_eps_rel, p.qp_active_set_iter),
      qp_speed_(p.qp_max_iter, p.qp_eps_abs, p.qp_eps_rel, p.qp_active_set_iter) {
  kp_ = per_block(p.kp, p.ktheta);
  kv_ = 2.0 * kp_.cwiseSqrt();
  lambda_d_inv_ = per_block(p.lambda_d_lin, p.lambda_d_rot).cwiseInverse();
  cd_ = per_block(p.cd_lin, p.cd_rot);
  q_d_ = p.q_posture;
  kdq_ = 2.0 * std::sqrt(p.kq);
  p_d_.setZero();
  R_d_.setIdentity();
  // -H^-1 c of the box-only QP 24b in closed form: H = Lambda^-2, c = -Lambda^-1 a, x = Lambda a
  qp_b_free.unconstrained = [this](BoxQP<6, 0>::VecX& x) { x.noalias() = -(model.Lam * na_); };
  qp_a.track_bounds = true;
  qp_b_free.track_bounds = true;
  na_.setZero();
  set_weights(safe_weights());
  tau_ext_.setZero();
  f_env_W_.setZero();
  q_star_.setZero();
  dq_star_.setZero();
  out = StepOutput{};
  out.weights_L = safe_weights();
  lb_a.setZero();
  ub_a.setZero();
}

void Controller::reset() {
  have_ref_ = false;
  have_xd_ = false;
  blender_.reset();
  fc_.reset();
  qp_a.reset();
  qp_b_free.reset();
  qp_b_cone.reset();
}

void Controller::set_target(const Vec3& p_d, const Eigen::Vector4d& quat_xyzw) {
  const Eigen::Quaterniond quat(quat_xyzw(3), quat_xyzw(0), quat_xyzw(1), quat_xyzw(2));
  pending_p_ = p_d;
  pending_R_ = quat.normalized().toRotationMatrix();
  new_target_ = true;
}

void Controller::set_agent_output(const Mat63& weights_L, const Vec6& f_d_L) {
  w_active_ = p_.off_level > 0.0 ? task_activation(weights_L, p_.off_level) : weights_L;
  fd_active_ = f_d_L;
}

Vec6 Controller::rotate_in(const Mat3& R, const Vec6& v) {
  Vec6 vL;
  vL.head<3>().noalias() = R.transpose() * v.head<3>();
  vL.tail<3>().noalias() = R.transpose() * v.tail<3>();
  return vL;
}

Vec6 Controller::rotate_out(const Mat3& R, const Vec6& vL) {
  Vec6 v;
  v.head<3>().noalias() = R * vL.head<3>();
  v.tail<3>().noalias() = R * vL.tail<3>();
  return v;
}

void Controller::step(const Vec7& q, const Vec7& dq, const Vec7& tau_ext, const Vec6& f_env, bool agent,
                      bool fresh, bool f_env_in_sensor) {
  const auto t0 = std::chrono::steady_clock::now();
  tau_ext_ = tau_ext;
  model.update(q, dq);
  if (new_target_) {
    p_d_ = pending_p_;
    R_d_ = pending_R_;
    have_xd_ = true;
    new_target_ = false;
  } else if (!have_xd_) {  // no target yet: hold the current pose
    p_d_ = model.p;
    R_d_ = model.R;
    have_xd_ = true;
  }
  weights(agent, fresh);
  vectors(f_env, f_env_in_sensor);
  assemble_a();
  joint_limit_.evaluate(model.q, model.dq);
  if (!(joint_box_evaluated_ && joint_limit_.unchanged)) qp_a.set_bounds(joint_limit_.lb, joint_limit_.ub);
  joint_box_evaluated_ = true;
  lb_a = joint_limit_.lb;
  ub_a = joint_limit_.ub;
  const bool ok_a = qp_a.solve();
  assemble_b(out.f_d_L);
  const bool ok_b = solve_b();
  command(ok_a && ok_b);
  // the step's monitoring: Theorem 4's power f_ctc^T xdot (rotation invariant: in L)
  out.power = fc_.f_ctc_L.dot(xdot_L_);
  if (out.power > p_.power_tol) ++power_violations;
  out.e_x_L = e_x_L_;
  out.f_env_L = f_env_L_;
  out.xdot_L = xdot_L_;
  out.f_ctc = f_ctc_;
  out.solve_us_a = qp_a.solve_us;
  out.status_a = qp_a.status;
  if (qp_b_used_cone_) {
    out.solve_us_b = qp_b_cone.solve_us;
    out.status_b = qp_b_cone.status;
  } else {
    out.solve_us_b = qp_b_free.solve_us;
    out.status_b = qp_b_free.status;
  }
  out.fallback = !(ok_a && ok_b);
  out.safe_share = blender_.beta;
  // eq. 8's diagonals in W: per 3-block, diag(R diag(d) R^T)_j = sum_k R_jk^2 d_k
  const Mat3 RR = model.R.cwiseProduct(model.R);
  for (int task = 0; task < 3; ++task) {
    out.weights_W_diag.row(task).head<3>() = (RR * out.weights_L.col(task).head<3>()).transpose();
    out.weights_W_diag.row(task).tail<3>() = (RR * out.weights_L.col(task).tail<3>()).transpose();
  }
  out.step_us = std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
}

void Controller::weights(bool agent, bool fresh) {
  if (agent) {
    blender_.step(&w_active_, &fd_active_, fresh);
  } else {
    blender_.step(nullptr, nullptr, fresh);
  }
  out.weights_L = blender_.weights_L;
  out.f_d_L = blender_.f_d_L;
  set_weights(out.weights_L);
}

void Controller::set_weights(const Mat63& w) {
  w1_ = w.col(0);
  w2_ = w.col(1);
  w3_ = w.col(2);
  fc_.share = w3_;
  for (int i = 0; i < 6; ++i) {  // argmax, the first of equal maxima
    int k = 0;
    if (w(i, 1) > w(i, k)) k = 1;
    if (w(i, 2) > w(i, k)) k = 2;
    out.dominant[i] = k;
  }
}

void Controller::vectors(const Vec6& f_env, bool f_env_in_sensor) {
  const auto& m = model;
  e_x_ = pose_error(p_d_, R_d_, m.p, m.R);  // e_x = x_d (-) x of eq. 10
  f_ext_.noalias() = m.JTpinv * tau_ext_;    // f_ext = J^{T+} tau_ext (eq. 12)
  const bool sensor = f_env_in_sensor && m.has_sensor_map;
  if (f_env_in_sensor && !sensor) {  // the sensor not rigid with the tcp: the general transform
    Mat3 R_WS;
    Vec3 p_WS;
    m.tool_pose(R_WS, p_WS);
    const Vec3 f = R_WS * f_env.head<3>();
    f_env_W_.head<3>() = f;
    f_env_W_.tail<3>() = R_WS * f_env.tail<3>() + (p_WS - m.p).cross(f);
  } else if (!sensor) {
    f_env_W_ = f_env;
  }
  e_x_L_ = rotate_in(m.R, e_x_);
  xdot_L_ = rotate_in(m.R, m.xdot);
  jdqd_L_ = rotate_in(m.R, m.Jdqd);
  f_ext_L_ = rotate_in(m.R, f_ext_);
  f_env_L_ = sensor ? Vec6(m.sensor_to_local * f_env) : rotate_in(m.R, f_env_W_);
  J_L_.topRows<3>().noalias() = m.R.transpose() * m.J.topRows<3>();
  J_L_.bottomRows<3>().noalias() = m.R.transpose() * m.J.bottomRows<3>();
  qdd_d_ = -p_.kq * m.q - kdq_ * m.dq + p_.kq * q_d_;  // eq. 23
  j_qdd_d_L_.noalias() = J_L_ * qdd_d_;
}

// QP 24a's H and c (services/controller/stacked_tasks.py, StackedTasks.assemble_a): IK of eq. 10-11
// with the idle axes, JC of eq. 23, the nullspace posture term and Tikhonov's.
void Controller::assemble_a() {
  const auto& m = model;
  const Mat67 WJ = w1_.asDiagonal() * J_L_;
  const Mat7 JtW1J = J_L_.transpose() * WJ;
  auto& H = qp_a.H;
  H.noalias() = J_L_.transpose() * J_L_;  // J^T (w1 + w2 + w3) J: IK and the idle-axis term
  H += p_.epsilon * JtW1J;                // JC: eps J^T w1 J
  H.diagonal().array() += p_.tikhonov_qdd;
  // -b^L - eps J_L qdd_d, b^L = K_p e_x^L - K_v xdot^L - (Jdot dq)^L
  const Vec6 nb = -kp_.cwiseProduct(e_x_L_) + kv_.cwiseProduct(xdot_L_) + jdqd_L_ - p_.epsilon * j_qdd_d_L_;
  qp_a.c.noalias() = WJ.transpose() * nb;
  // the posture term lambda_p P (qdd - qdd_d), P = B - J^T Lambda J
  Mat67 LJ;
  LJ.noalias() = m.Lam * m.J;
  Mat7 P = m.B;
  P.noalias() -= m.J.transpose() * LJ;
  P *= p_.posture_weight;
  H += P;
  qp_a.c.noalias() -= P * qdd_d_;
}

// QP 24b's H and c (StackedTasks.assemble_b): AC's f_adm (eq. 17-18), FC's f_ctc (eq. 20),
// decoupled, both weighted in Lambda^-1 f.
void Controller::assemble_b(const Vec6& f_d_L) {
  const auto& m = model;
  const auto& xdot = m.xdot;
  Vec6 u;
  if (p_.ac_consistent) {  // f_adm = Lambda (Lambda_d^-1 (f_ext - C_d xdot) - Jdot dq) - f_ext
    u = -lambda_d_inv_.cwiseProduct(cd_).cwiseProduct(xdot) - m.Jdqd + lambda_d_inv_.cwiseProduct(f_ext_);
    f_adm_.noalias() = m.Lam * u;
    f_adm_ -= f_ext_;
  } else {  // the printed eq. 18: f_adm = (Lambda Lambda_d^-1 - I) f_ext - (C_d J + Lambda Jdot) dq
    u = -m.Jdqd + lambda_d_inv_.cwiseProduct(f_ext_);
    f_adm_.noalias() = m.Lam * u;
    f_adm_ -= cd_.cwiseProduct(xdot) + f_ext_;
  }
  fc_.update_local(f_env_L_, f_d_L, xdot_L_);
  f_ctc_ = rotate_out(m.R, fc_.f_ctc_L);
  // Lambda^-1 f_adm, Lambda^-1 f_ctc in L
  const Vec6 a_adm_L = rotate_in(m.R, m.Lam_inv.transpose() * f_adm_);
  Vec6 a_ctc_L = rotate_in(m.R, m.Lam_inv.transpose() * f_ctc_);
  // FC's decoupling: a_ctc^L -= D^T Lambda^-1 f_env - diag(Lambda_L^-1) f_env^L
  const Vec6 f_env_W = rotate_out(m.R, f_env_L_);
  const Vec6 t6L = rotate_in(m.R, m.Lam_inv * f_env_W);
  Vec6 diag_L;
  diag_L.head<3>() = (m.Lam_inv.topLeftCorner<3, 3>() * m.R).cwiseProduct(m.R).colwise().sum().transpose();
  diag_L.tail<3>() = (m.Lam_inv.bottomRightCorner<3, 3>() * m.R).cwiseProduct(m.R).colwise().sum().transpose();
  a_ctc_L += diag_L.cwiseProduct(f_env_L_) - t6L;
  const Vec6 na_L = -w2_.cwiseProduct(a_adm_L) - w3_.cwiseProduct(a_ctc_L);  // -a^L
  na_ = rotate_out(m.R, na_L);
  qp_b_free.c.noalias() = m.Lam_inv * na_;
  qp_b_free.H.noalias() = m.Lam_inv * m.Lam_inv;
}

// QP 24b within the wrench box, with eq. 9's cone while the tool's z is in contact.
bool Controller::solve_b() {
  const double normal_sign = fc_.in_contact[2] ? fc_.sign(2) : 0.0;
  if (!wrench_box_set_) {  // the constant box +-f_max
    qp_b_free.set_bounds(-p_.f_max, p_.f_max);
    qp_b_cone.set_bounds(-p_.f_max, p_.f_max);
    wrench_box_set_ = true;
  }
  qp_b_used_cone_ = p_.friction_cone && normal_sign != 0.0;
  if (!qp_b_used_cone_) return qp_b_free.solve();
  cone_.update(model.R, normal_sign);
  qp_b_cone.H = qp_b_free.H;
  qp_b_cone.c = qp_b_free.c;
  qp_b_cone.G = cone_.G;
  qp_b_cone.h_u = cone_.h;
  return qp_b_cone.solve();
}

void Controller::command(bool solved) {
  const auto& m = model;
  out.f_ope_L = f_ext_L_ - f_env_L_;  // f_ope = f_ext - f_env (eq. 12, the F/T), L
  out.torque_saturated = out.accel_clipped = out.speed_limited = false;
  if (!solved) {  // gravity compensation + joint damping, within the torque limits
    ++fallbacks;
    out.tau = (m.g - p_.fallback_damping.cwiseProduct(m.dq)).cwiseMax(-p_.tau_max).cwiseMin(p_.tau_max);
    have_ref_ = false;
    out.qdd_star.setZero();
    out.f_star.setZero();
    return;
  }
  out.qdd_star = qp_a.x;
  out.f_star = qp_b_used_cone_ ? qp_b_cone.x : qp_b_free.x;
  torque(out.qdd_star, out.f_star, rotate_out(m.R, out.f_ope_L));
}

// Eq. 4: tau = B (qdd* + qdd_pd) + J^T f* + h + g, eq. 5's feedback re-anchored off IK, eq. 6-7's
// reference, and the command within the joint box, the tool-speed row and the torque limits
// (services/controller/torque_law.py, TorqueLaw.torque).
void Controller::torque(const Vec7& qdd_star, const Vec6& f_star, const Vec6& f_ope) {
  const auto& m = model;
  if (!have_ref_) {
    q_star_ = m.q;
    dq_star_ = m.dq;
    have_ref_ = true;
  }
  // err = [q* - q; dq* - dq] re-anchored to the IK share: J^+ D diag(w1^L) D^T J err
  Eigen::Matrix<double, 6, 2> C;
  C.col(0).noalias() = m.J * (q_star_ - m.q);
  C.col(1).noalias() = m.J * (dq_star_ - m.dq);
  for (int k = 0; k < 2; ++k) {
    const Vec6 cL = rotate_in(m.R, C.col(k)).cwiseProduct(w1_);
    C.col(k) = rotate_out(m.R, cL);
  }
  Vec7 err_q = m.JTpinv.transpose() * C.col(0);
  Vec7 err_dq = m.JTpinv.transpose() * C.col(1);
  const double dev = p_.qstar_max_dev;
  err_q = err_q.cwiseMax(-dev).cwiseMin(dev);
  err_dq = err_dq.cwiseMax(-10.0 * dev).cwiseMin(10.0 * dev);
  q_star_ = m.q + err_q;
  dq_star_ = m.dq + err_dq;
  Vec7 qdd = p_.cp * err_q + p_.cv * err_dq;  // eq. 5
  qdd += qdd_star;
  qdd.noalias() += m.BinvJT * f_star;
  // what the operator's push adds: B^-1 (J^T f_ope + tau_ext - J^T f_ext)
  Vec7 a_ext;
  a_ext.noalias() = m.BinvJT * f_ope;
  Vec7 tau_rest = tau_ext_;
  tau_rest.noalias() -= m.J.transpose() * f_ext_;
  a_ext += m.solve_inertia(tau_rest);
  const Vec7 lo = lb_a - a_ext, hi = ub_a - a_ext;  // lb <= a + a_ext <= ub
  Vec7 a = qdd.cwiseMax(lo).cwiseMin(hi);
  const bool clipped = (a.array() != qdd.array()).any();
  if (clipped) scale_into_bounds(qdd, lo, hi, m.J, m.JTpinv, a);
  bool slow = speed_limit_.exceeded(m.xdot, m.J, m.Jdqd, a, a_ext);
  const Vec7 a_box = a;
  double bound = 0.0;
  if (slow) {  // the nearest acceleration within the box and the tool-speed row
    ++speed_limits;
    bound = speed_limit_.bound(m.xdot, m.J);
    slow = project_into_box_and_row(a, lo, hi, speed_limit_.row, bound);
  }
  Vec7 tau = m.B * a + m.nle;
  const bool sat = (tau.array().abs() > p_.tau_max.array()).any();
  if (sat) {
    ++torque_projections;
    const Vec7& a_cmd = slow ? a_box : a;
    bool ok = slow && qp_speed_.project(a_cmd, lo, hi, m.B, m.nle, p_.tau_max, &speed_limit_.row, bound);
    const Vec7* x = &qp_speed_.x;
    if (!ok) {  // no speed row, or not reachable within the torques: the other limits still hold
      slow = false;
      ok = qp_tau_.project(a_cmd, lo, hi, m.B, m.nle, p_.tau_max, nullptr, 0.0);
      x = &qp_tau_.x;
    }
    if (ok) tau = m.B * (*x) + m.nle;
    tau = tau.cwiseMax(-p_.tau_max).cwiseMin(p_.tau_max);
  }
  // advance the reference to the next instant, eq. 6-7
  const double dt = p_.dt;
  q_star_ += dt * dq_star_ + 0.5 * dt * dt * qdd_star;
  dq_star_ += dt * qdd_star;
  out.tau = tau;
  out.torque_saturated = sat;
  out.accel_clipped = clipped;
  out.speed_limited = slow;
}

}  // namespace a3cqp
