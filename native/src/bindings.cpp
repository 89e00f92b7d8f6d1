// Python bindings of the compiled step (module a3cqp_step): the parameters, the controller, and
// read-only numpy views of its outputs (services/controller/compiled.py wraps them as the
// controller's StepResult).
#include <nanobind/eigen/dense.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#include "controller.hpp"

namespace nb = nanobind;
using namespace a3cqp;

namespace {

using RowsIn = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
template <int Size>
using VectorIn = nb::ndarray<const double, nb::shape<Size>, nb::device::cpu>;  // any stride, read-only too

template <int Size>
Eigen::Matrix<double, Size, 1> vector_of(const VectorIn<Size>& a) {  // called as vector_of<Size>(a)
  Eigen::Matrix<double, Size, 1> v;
  for (int i = 0; i < Size; ++i) v(i) = a(i);
  return v;
}

template <typename M>
Eigen::Map<const M> rows_of(const RowsIn& a, size_t k) {
  return Eigen::Map<const M>(a.data() + k * a.shape(1));
}

void check_rows(const RowsIn& a, size_t n, size_t cols, const char* name) {
  if (a.shape(0) != n || a.shape(1) != cols) {
    throw nb::value_error((std::string(name) + ": expected shape (steps, " + std::to_string(cols) + ")").c_str());
  }
}

}  // namespace

NB_MODULE(a3cqp_step, m) {
  m.doc() = "The compiled 1 kHz step of the a3cqp controller (services/controller/compiled.py)";
  // a controller still referenced when the interpreter exits (a node's, a thread's) is no leak to report
  nb::set_leak_warnings(false);

  nb::class_<ContactForceParams>(m, "ContactForceParams")
      .def(nb::init<>())
      .def_rw("contact_force", &ContactForceParams::contact_force)
      .def_rw("default_sign", &ContactForceParams::default_sign)
      .def_rw("friction_aware", &ContactForceParams::friction_aware)
      .def_rw("mu", &ContactForceParams::mu)
      .def_rw("ki_dt", &ContactForceParams::ki_dt)
      .def_rw("damping", &ContactForceParams::damping)
      .def_rw("press_walls", &ContactForceParams::press_walls)
      .def_rw("ki_max_speed", &ContactForceParams::ki_max_speed)
      .def_rw("guard_speed", &ContactForceParams::guard_speed)
      .def_rw("guard_damping", &ContactForceParams::guard_damping);

  nb::class_<StepParams>(m, "StepParams")
      .def(nb::init<>())
      .def_rw("urdf_path", &StepParams::urdf_path)
      .def_rw("tcp_frame", &StepParams::tcp_frame)
      .def_rw("tool_frame", &StepParams::tool_frame)
      .def_rw("armature", &StepParams::armature)
      .def_rw("dt", &StepParams::dt)
      .def_rw("lambda_damping", &StepParams::lambda_damping)
      .def_rw("tau_max", &StepParams::tau_max)
      .def_rw("dq_max", &StepParams::dq_max)
      .def_rw("ddq_max", &StepParams::ddq_max)
      .def_rw("fallback_damping", &StepParams::fallback_damping)
      .def_rw("q_posture", &StepParams::q_posture)
      .def_rw("q_margin", &StepParams::q_margin)
      .def_rw("kp", &StepParams::kp)
      .def_rw("ktheta", &StepParams::ktheta)
      .def_rw("kq", &StepParams::kq)
      .def_rw("epsilon", &StepParams::epsilon)
      .def_rw("posture_weight", &StepParams::posture_weight)
      .def_rw("tikhonov_qdd", &StepParams::tikhonov_qdd)
      .def_rw("off_level", &StepParams::off_level)
      .def_rw("safe_blend_tau", &StepParams::safe_blend_tau)
      .def_rw("cp", &StepParams::cp)
      .def_rw("cv", &StepParams::cv)
      .def_rw("qstar_max_dev", &StepParams::qstar_max_dev)
      .def_rw("lambda_d_lin", &StepParams::lambda_d_lin)
      .def_rw("lambda_d_rot", &StepParams::lambda_d_rot)
      .def_rw("cd_lin", &StepParams::cd_lin)
      .def_rw("cd_rot", &StepParams::cd_rot)
      .def_rw("ac_consistent", &StepParams::ac_consistent)
      .def_rw("f_max", &StepParams::f_max)
      .def_rw("friction_cone", &StepParams::friction_cone)
      .def_rw("mu", &StepParams::mu)
      .def_rw("fc", &StepParams::fc)
      .def_rw("tcp_speed_limit", &StepParams::tcp_speed_limit)
      .def_rw("tcp_brake_acc", &StepParams::tcp_brake_acc)
      .def_rw("power_tol", &StepParams::power_tol)
      .def_rw("qp_max_iter", &StepParams::qp_max_iter)
      .def_rw("qp_active_set_iter", &StepParams::qp_active_set_iter)
      .def_rw("qp_eps_abs", &StepParams::qp_eps_abs)
      .def_rw("qp_eps_rel", &StepParams::qp_eps_rel);

  constexpr auto view = nb::rv_policy::reference_internal;
  nb::class_<Controller>(m, "Controller")
      .def(nb::init<const StepParams&>(), nb::arg("params"))
      .def(
          "set_target",
          [](Controller& c, const VectorIn<3>& p_d, const VectorIn<4>& quat_xyzw) {
            c.set_target(vector_of<3>(p_d), vector_of<4>(quat_xyzw));
          },
          nb::arg("p_d"), nb::arg("quat_xyzw"))
      .def(
          "set_agent_output",
          [](Controller& c, const nb::ndarray<const double, nb::shape<6, 3>, nb::device::cpu>& weights_L,
             const VectorIn<6>& f_d_L) {
            Mat63 w;
            for (int i = 0; i < 6; ++i)
              for (int j = 0; j < 3; ++j) w(i, j) = weights_L(i, j);
            c.set_agent_output(w, vector_of<6>(f_d_L));
          },
          nb::arg("weights_L"), nb::arg("f_d_L"))
      .def(
          "step",
          [](Controller& c, const VectorIn<N>& q, const VectorIn<N>& dq, const VectorIn<N>& tau_ext,
             const VectorIn<6>& f_env, bool agent, bool fresh, bool f_env_in_sensor) {
            c.step(vector_of<N>(q), vector_of<N>(dq), vector_of<N>(tau_ext), vector_of<6>(f_env), agent, fresh,
                   f_env_in_sensor);
          },
          nb::arg("q"), nb::arg("dq"), nb::arg("tau_ext"), nb::arg("f_env"), nb::arg("agent"), nb::arg("fresh"),
          nb::arg("f_env_in_sensor"))
      .def("reset", &Controller::reset)
      .def(
          "run",
          [](Controller& c, const RowsIn& q, const RowsIn& dq, const RowsIn& tau_ext, const RowsIn& f_env) {
            const size_t n = q.shape(0);
            check_rows(q, n, N, "q");
            check_rows(dq, n, N, "dq");
            check_rows(tau_ext, n, N, "tau_ext");
            check_rows(f_env, n, 6, "f_env");
            nb::gil_scoped_release release;
            for (size_t k = 0; k < n; ++k) {
              c.step(rows_of<Vec7>(q, k), rows_of<Vec7>(dq, k), rows_of<Vec7>(tau_ext, k), rows_of<Vec6>(f_env, k),
                     true, true, false);
            }
          },
          nb::arg("q"), nb::arg("dq"), nb::arg("tau_ext"), nb::arg("f_env"),
          "Step through recorded inputs (rows) in C++, with the last agents' output and target: "
          "the step's cost without Python's")
      // the outputs of the last step (numpy views into the controller: copy what you keep)
      .def_prop_ro("tau", [](Controller& c) -> const Vec7& { return c.out.tau; }, view)
      .def_prop_ro("qdd_star", [](Controller& c) -> const Vec7& { return c.out.qdd_star; }, view)
      .def_prop_ro("f_star", [](Controller& c) -> const Vec6& { return c.out.f_star; }, view)
      .def_prop_ro("e_x_L", [](Controller& c) -> const Vec6& { return c.out.e_x_L; }, view)
      .def_prop_ro("f_env_L", [](Controller& c) -> const Vec6& { return c.out.f_env_L; }, view)
      .def_prop_ro("f_ope_L", [](Controller& c) -> const Vec6& { return c.out.f_ope_L; }, view)
      .def_prop_ro("xdot_L", [](Controller& c) -> const Vec6& { return c.out.xdot_L; }, view)
      .def_prop_ro("weights_L", [](Controller& c) -> const Mat63& { return c.out.weights_L; }, view)
      .def_prop_ro("f_d_L", [](Controller& c) -> const Vec6& { return c.out.f_d_L; }, view)
      .def_prop_ro("weights_W_diag", [](Controller& c) -> const Eigen::Matrix<double, 3, 6>& {
        return c.out.weights_W_diag; }, view)
      .def_prop_ro("f_ctc", [](Controller& c) -> const Vec6& { return c.out.f_ctc; }, view)
      .def_prop_ro("dominant", [](Controller& c) {
        const auto& d = c.out.dominant;
        return nb::make_tuple(d[0], d[1], d[2], d[3], d[4], d[5]); })
      .def_prop_ro("flags", [](Controller& c) {
        const auto& o = c.out;
        return nb::make_tuple(o.power, o.solve_us_a, o.solve_us_b, o.safe_share, o.status_a, o.status_b,
                              o.fallback, o.torque_saturated, o.accel_clipped, o.speed_limited); },
        "(power, solve_us_a, solve_us_b, safe_share, status_a, status_b, fallback, torque_saturated, "
        "accel_clipped, speed_limited) of the last step")
      .def_prop_ro("step_us", [](Controller& c) { return c.out.step_us; },
                   "the last step's own wall time in C++ [us] (without its caller's)")
      .def_ro("fallbacks", &Controller::fallbacks)
      .def_ro("power_violations", &Controller::power_violations)
      .def_ro("torque_projections", &Controller::torque_projections)
      .def_ro("speed_limits", &Controller::speed_limits)
      .def_prop_ro("piqp_solves", [](Controller& c) {
        return nb::make_tuple(c.qp_a.piqp_solves, c.qp_b_free.piqp_solves, c.qp_b_cone.piqp_solves); },
        "the solves that needed PIQP (not the closed form or the active-set steps): QP 24a, QP 24b "
        "without and with the cone's rows")
      // the model at the last step
      .def_prop_ro("q", [](Controller& c) -> const Vec7& { return c.model.q; }, view)
      .def_prop_ro("p", [](Controller& c) -> const Vec3& { return c.model.p; }, view)
      .def_prop_ro("R", [](Controller& c) -> const Mat3& { return c.model.R; }, view)
      .def_prop_ro("gravity", [](Controller& c) -> const Vec7& { return c.model.g; }, view)
      .def_prop_ro("q_min", [](Controller& c) -> const Vec7& { return c.model.q_min; }, view)
      .def_prop_ro("q_max", [](Controller& c) -> const Vec7& { return c.model.q_max; }, view)
      // this step's QP terms and QP 24a's box (QP 24b's terms are shared by its two QPs)
      .def_prop_ro("H_a", [](Controller& c) -> const Mat7& { return c.qp_a.H; }, view)
      .def_prop_ro("c_a", [](Controller& c) -> const Vec7& { return c.qp_a.c; }, view)
      .def_prop_ro("H_b", [](Controller& c) -> const Mat6& { return c.qp_b_free.H; }, view)
      .def_prop_ro("c_b", [](Controller& c) -> const Vec6& { return c.qp_b_free.c; }, view)
      .def_prop_ro("lb_a", [](Controller& c) -> const Vec7& { return c.lb_a; }, view)
      .def_prop_ro("ub_a", [](Controller& c) -> const Vec7& { return c.ub_a; }, view)
      .def(
          "task_state",
          [](const Controller& c) {
            const auto& m = c.model;
            const TaskInputs v = c.task_inputs();
            nb::dict d;
            d["q"] = Vec7(m.q);
            d["dq"] = Vec7(m.dq);
            d["p"] = Vec3(m.p);
            d["R"] = Mat3(m.R);
            d["J"] = Mat67(m.J);
            d["Jdqd"] = Vec6(m.Jdqd);
            d["xdot"] = Vec6(m.xdot);
            d["B"] = Mat7(m.B);
            d["Lam"] = Mat6(m.Lam);
            d["Lam_inv"] = Mat6(m.Lam_inv);
            d["e_x"] = v.e_x;
            d["qdd_d"] = v.qdd_d;
            d["f_ext"] = v.f_ext;
            d["f_env_L"] = v.f_env_L;
            d["f_ctc_L"] = v.f_ctc_L;
            d["weights_L"] = Mat63(c.out.weights_L);
            return d;
          },
          "what the tasks read at the last step (copies): the model's terms and the step's vectors, "
          "as services.controller.cost_tasks.StepState takes them");

  m.def("status_name", [](int status) { return std::string(BoxQP<N, 0>::status_name(status)); },
        nb::arg("status"), "PIQP's name of a solver status (as the Python backend reports it)");
}
