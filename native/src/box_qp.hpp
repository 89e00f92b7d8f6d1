// The QPs of eq. 24 on PIQP's dense solver (services/controller/qp.py: BoxQP, AccelerationQP, WrenchQP,
// TorqueLimitQP), with fixed sizes:
//   min 1/2 x^T H x + c^T x   s.t.  x_l <= x <= x_u,  G x <= h_u  (and h_l <= G x when two_sided).
// A solve first tries the closed form x = -H^-1 c (QPs with rows: accepted when it satisfies every bound
// and row) or primal-dual active-set steps warm-started from the last active set (box-only QPs); only
// when neither gives the solution is PIQP called. A PIQP solve is ok when its status is PIQP_SOLVED and
// x is finite. The PIQP solver is set up once, at construction (its setup allocates, its updates do not);
// after a failure or a reset the next PIQP solve passes all the data anew, as the Python's fresh setup.
#pragma once

#include <array>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <optional>

#include "types.hpp"
#include "piqp/piqp.hpp"

namespace a3cqp {

template <int NX, int NI>  // NX variables, NI inequality rows (NI = 0: box only)
class BoxQP {
  static_assert(NX > 0 && NI >= 0, "BoxQP needs NX > 0 variables and NI >= 0 rows");

 public:
  using VecX = Eigen::Matrix<double, NX, 1>;
  using MatX = Eigen::Matrix<double, NX, NX>;
  using MatG = Eigen::Matrix<double, NI, NX>;
  using VecI = Eigen::Matrix<double, NI, 1>;

  explicit BoxQP(int max_iter = 50, double eps_abs = 1e-7, double eps_rel = 1e-7, int as_iter = 8)
      : active_set_iter(as_iter), max_iter_(max_iter), eps_abs_(eps_abs), eps_rel_(eps_rel) {
    H.setZero();
    c.setZero();
    x_l.setConstant(-kInf);
    x_u.setConstant(kInf);
    G.setZero();
    h_l.setConstant(-kInf);
    h_u.setConstant(kInf);
    x.setZero();
    lo_.fill(false);
    up_.fill(false);
    free_.setOnes();
    sgn_.setZero();
    xa_.setZero();
    rhs_.setZero();
    y_mult_.setZero();
    y_lo_.setZero();
    y_up_.setZero();
    box_lo_.setZero();
    box_up_.setZero();
    Ht_.setZero();
    new_solver();  // set up once, here: PIQP's setup allocates, its update does not
  }

  MatX H;                 // symmetric
  VecX c;
  VecX x_l, x_u;          // -inf / +inf at start
  MatG G;
  VecI h_l, h_u;          // -inf / +inf at start; h_l is used only when two_sided
  bool two_sided = false;
  bool closed_form = true;    // try the closed form / active-set steps before PIQP
  bool track_bounds = false;  // keep the held values and box rows while the sets and bounds stay
                              // (the bounds are then to be changed only through set_bounds)
  int active_set_iter;        // updates of the warm active set before PIQP
  std::function<void(VecX&)> unconstrained;  // optional: writes -H^-1 c into its argument

  VecX x;
  int status = piqp::PIQP_UNSOLVED;
  int iterations = 0;
  double solve_us = 0.0;
  int failures = 0;
  int piqp_solves = 0;  // solves that needed PIQP

  static const char* status_name(int s) {
    switch (s) {
      case piqp::PIQP_SOLVED: return "PIQP_SOLVED";
      case piqp::PIQP_MAX_ITER_REACHED: return "PIQP_MAX_ITER_REACHED";
      case piqp::PIQP_PRIMAL_INFEASIBLE: return "PIQP_PRIMAL_INFEASIBLE";
      case piqp::PIQP_DUAL_INFEASIBLE: return "PIQP_DUAL_INFEASIBLE";
      case piqp::PIQP_NUMERICS: return "PIQP_NUMERICS";
      case piqp::PIQP_UNSOLVED: return "PIQP_UNSOLVED";
      case piqp::PIQP_INVALID_SETTINGS: return "PIQP_INVALID_SETTINGS";
      default: return "PIQP_UNKNOWN";
    }
  }

  // BoxQP.set_bounds: x_l, x_u = lb, ub (the way to change them when track_bounds is set).
  void set_bounds(const VecX& lb, const VecX& ub) {
    x_l = lb;
    x_u = ub;
    xa_valid_ = box_valid_ = false;
  }

  // BoxQP.solve: true when solved (closed form, active-set steps, or PIQP).
  bool solve() {
    const auto t0 = std::chrono::steady_clock::now();
    if (closed_form) {
      bool done;
      if constexpr (NI > 0) {
        done = try_closed_form();
        if (done) iterations = 0;
      } else {
        done = try_active_set();
      }
      if (done) {
        status = piqp::PIQP_SOLVED;
        solve_us = elapsed_us(t0);
        return true;
      }
    }
    ++piqp_solves;
    Ht_ = H.transpose();  // PIQP reads the upper triangle of P = H^T, as the Python passes H.T
    if (fresh_) {  // the Python's fresh setup: every datum anew (PIQP's solve starts from scratch)
      solver_->update(Ht_, c, piqp::nullopt, piqp::nullopt, g_arg(), hl_arg(), hu_arg(), x_l, x_u);
      fresh_ = false;
    } else if (two_sided) {
      solver_->update(Ht_, c, piqp::nullopt, piqp::nullopt, g_arg(), hl_arg(), hu_arg(), x_l, x_u);
    } else if (NI > 0) {
      solver_->update(Ht_, c, piqp::nullopt, piqp::nullopt, g_arg(), piqp::nullopt, hu_arg(), x_l, x_u);
    } else {
      solver_->update(Ht_, c, piqp::nullopt, piqp::nullopt, piqp::nullopt, piqp::nullopt, piqp::nullopt,
                      x_l, x_u);
    }
    const piqp::Status st = solver_->solve();
    const piqp::Result<double>& result = solver_->result();
    status = st;
    iterations = static_cast<int>(result.info.iter);
    bool ok = st == piqp::PIQP_SOLVED;
    if (ok) {
      x = result.x;
      ok = std::isfinite(sum(x));  // NaN or inf anywhere makes the sum non-finite
      if (ok && closed_form && NI == 0) {  // warm set of the next active-set steps
        Mask lo, up;
        for (int i = 0; i < NX; ++i) {
          const double span = 1e-6 * (1.0 + std::abs(x[i]));
          lo[i] = x[i] <= x_l[i] + span;
          up[i] = x[i] >= x_u[i] - span;
        }
        set_active(lo, up);
      }
    }
    if (!ok) {
      ++failures;
      fresh_ = true;  // no warm start from a failed solve
    }
    solve_us = elapsed_us(t0);
    return ok;
  }

  // BoxQP.reset: the next PIQP solve starts afresh; the warm active set is dropped.
  void reset() {
    fresh_ = true;
    Mask none;
    none.fill(false);
    set_active(none, none);
  }

 protected:
  using Mask = std::array<bool, NX>;

  static double elapsed_us(std::chrono::steady_clock::time_point t0) {
    return std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();
  }

  // In index order, as numpy's sum of up to 7 entries.
  template <typename V>
  static double sum(const V& v) {
    double s = 0.0;
    for (int i = 0; i < v.size(); ++i) s += v[i];
    return s;
  }

  // The row arguments PIQP gets (none for a box-only QP).
  piqp::optional<piqp::CMatRef<double>> g_arg() const {
    if constexpr (NI > 0) return piqp::CMatRef<double>(G);
    return piqp::nullopt;
  }
  piqp::optional<piqp::CVecRef<double>> hl_arg() const {
    if constexpr (NI > 0) return piqp::CVecRef<double>(h_l);
    return piqp::nullopt;
  }
  piqp::optional<piqp::CVecRef<double>> hu_arg() const {
    if constexpr (NI > 0) return piqp::CVecRef<double>(h_u);
    return piqp::nullopt;
  }

  // BoxQP._new_solver: the DenseSolver with the settings, set up once (at construction) on the current
  // data; later solves update it (all the data after a failure or a reset: as a fresh setup).
  void new_solver() {
    solver_.emplace();
    piqp::Settings<double>& s = solver_->settings();
    s.max_iter = max_iter_;
    s.eps_abs = eps_abs_;
    s.eps_rel = eps_rel_;
    s.verbose = false;
    s.compute_timings = false;
    // the rows as 0 <= 1 until the first solve passes them (PIQP warns of rows with no finite bound)
    if constexpr (NI > 0) {
      const VecI placeholder = VecI::Ones();
      solver_->setup(Ht_, c, piqp::nullopt, piqp::nullopt, g_arg(), hl_arg(), piqp::CVecRef<double>(placeholder),
                     x_l, x_u);
    } else {
      solver_->setup(Ht_, c, piqp::nullopt, piqp::nullopt, g_arg(), hl_arg(), hu_arg(), x_l, x_u);
    }
  }

  // BoxQP._try_closed_form: x = -H^-1 c if it satisfies every bound and row (then it is the solution);
  // false otherwise (x untouched).
  bool try_closed_form() {
    llt_.compute(H);  // reads the lower triangle of H, as dposv on H.T (upper)
    if (llt_.info() != Eigen::Success) return false;
    VecX xs = -c;
    llt_.solveInPlace(xs);
    for (int i = 0; i < NX; ++i)  // a NaN never passes
      if (!(xs[i] >= x_l[i]) || !(xs[i] <= x_u[i])) return false;
    if (!std::isfinite(sum(xs))) return false;
    if constexpr (NI > 0) {
      Gx_.noalias() = G * xs;
      for (int r = 0; r < NI; ++r)
        if (!(Gx_[r] <= h_u[r])) return false;
      if (two_sided)
        for (int r = 0; r < NI; ++r)
          if (!(Gx_[r] >= h_l[r])) return false;
    }
    x = xs;
    return true;
  }

  // BoxQP._set_active: hold the bounds of lo / up in the next active-set step.
  void set_active(const Mask& lo, const Mask& up) {
    xa_valid_ = false;
    n_held_ = 0;
    n_both_ = 0;
    for (int i = 0; i < NX; ++i) {
      lo_[i] = lo[i];
      up_[i] = up[i];
      const bool held = lo[i] || up[i];
      n_held_ += held;
      n_both_ += lo[i] && up[i];
      free_[i] = held ? 0.0 : 1.0;
      sgn_[i] = static_cast<double>(lo[i]) - static_cast<double>(up[i]);
    }
  }

  // BoxQP._try_active_set: primal-dual active-set steps on a box-only QP from the warm set. Each step
  // solves with the held bounds fixed ([H_FF 0; 0 I] x = [-c_F - H_FA x_A; x_A]); done when x is in the
  // box and every held bound's multiplier sgn (H x + c) is >= -1e-9 (x is then the unique solution);
  // otherwise the sets are updated, at most active_set_iter times. False: not found (x untouched).
  bool try_active_set() {
    const bool tracked = track_bounds;
    if (!(box_valid_ && tracked)) {  // the box rows of the KKT test
      box_lo_ = -x_l;
      box_up_ = x_u;
      box_valid_ = true;
    }
    if (n_both_) {  // held at both bounds only while the interval is one point
      bool any_stale = false;
      Mask lo = lo_, up = up_;
      for (int i = 0; i < NX; ++i) {
        const bool stale = lo_[i] && up_[i] && (x_l[i] < x_u[i]);
        if (stale) {
          any_stale = true;
          lo[i] = false;
          up[i] = false;
        }
      }
      if (any_stale) set_active(lo, up);
    }
    for (int k = 0; k < active_set_iter + 1; ++k) {
      const int held = n_held_;
      if (held) {
        if (!(xa_valid_ && tracked)) {  // the held values
          for (int i = 0; i < NX; ++i) {
            double v = 0.0;
            if (lo_[i]) v = x_l[i];
            if (up_[i]) v = x_u[i];
            xa_[i] = v;
          }
          xa_valid_ = true;
        }
        rhs_.noalias() = H * xa_;
        rhs_ += c;
        rhs_ = xa_ - rhs_.cwiseProduct(free_);
        for (int j = 0; j < NX; ++j)
          for (int i = 0; i < NX; ++i) M_(i, j) = H(i, j) * (free_[i] * free_[j]);
        for (int i = 0; i < NX; ++i)
          if (!free_[i]) M_(i, i) += 1.0;
        llt_.compute(M_);  // M symmetric: its lower triangle, as dposv on M.T (upper)
        if (llt_.info() != Eigen::Success) return false;
        llt_.solveInPlace(rhs_);
      } else if (unconstrained) {
        unconstrained(rhs_);
      } else {
        llt_.compute(H);
        if (llt_.info() != Eigen::Success) return false;
        rhs_ = -c;
        llt_.solveInPlace(rhs_);
      }
      // the KKT test: box rows x - x_l >= 0, x_u - x >= 0 and, when held, sgn (H x + c) >= -1e-9; as in
      // the Python's one product, a non-finite x_j makes every row but its own NaN (0 * x_j)
      int n_bad = 0, bad = -1;
      for (int i = 0; i < NX; ++i)
        if (!std::isfinite(rhs_[i])) {
          ++n_bad;
          bad = i;
        }
      const double nan = std::numeric_limits<double>::quiet_NaN();
      bool ok = true;
      for (int i = 0; i < NX; ++i) {
        const double z = (n_bad > 1 || (n_bad == 1 && bad != i)) ? nan : 0.0;
        y_lo_[i] = z + (rhs_[i] + box_lo_[i]);
        y_up_[i] = z + (-rhs_[i] + box_up_[i]);
        ok = ok && y_lo_[i] >= 0.0 && y_up_[i] >= 0.0;
      }
      if (held) {
        for (int i = 0; i < NX; ++i) {
          y_mult_[i] = (sgn_[i] * H.row(i)).dot(rhs_) + sgn_[i] * c[i];
          ok = ok && y_mult_[i] >= kMultTol;
        }
      }
      if (ok) {
        x = rhs_;
        iterations = held ? k + 1 : 0;
        return true;
      }
      if (k == active_set_iter) return false;
      // the semismooth Newton update: hold what left the box, keep held bounds whose multiplier holds
      Mask lo, up;
      for (int i = 0; i < NX; ++i) {
        lo[i] = y_lo_[i] < 0.0;  // x < x_l
        up[i] = y_up_[i] < 0.0;  // x > x_u
        if (held) {
          const bool keep = y_mult_[i] >= kMultTol;
          lo[i] = lo[i] || (lo_[i] && keep);
          up[i] = up[i] || (up_[i] && keep);
        }
        const bool pinned = x_l[i] >= x_u[i];  // an interval of one point: held at both bounds
        lo[i] = lo[i] || pinned;
        up[i] = up[i] || pinned;
      }
      if (lo == lo_ && up == up_) return false;  // no change: not converging (rounding)
      set_active(lo, up);
    }
    return false;
  }

  static constexpr double kMultTol = -1e-9;  // on the multipliers [units of H x]: rounding only

  int max_iter_;
  double eps_abs_, eps_rel_;
  std::optional<piqp::DenseSolver<double>> solver_;
  bool fresh_ = true;  // the next PIQP solve passes all the data (the Python sets a solver up then)
  MatX Ht_;
  Eigen::LLT<MatX, Eigen::Lower> llt_;
  VecI Gx_;
  // active-set state: bounds held at lower / upper, 1.0 where free, +1 held at lower / -1 at upper
  Mask lo_, up_;
  int n_held_ = 0;
  int n_both_ = 0;  // held at both bounds (pinned: x_l = x_u)
  VecX free_, sgn_;
  MatX M_;
  VecX xa_;   // the held values (0 where free)
  VecX rhs_;  // the step's right-hand side, then its x
  VecX y_mult_, y_lo_, y_up_;  // rows of the KKT test
  VecX box_lo_, box_up_;       // -x_l and x_u as the box rows last saw them
  bool xa_valid_ = false, box_valid_ = false;
};

// AccelerationQP (24a): qdd in R^7, box only.
using AccelerationQP = BoxQP<N, 0>;

// WrenchQP (24b): f in R^6, box and NI rows (4: the friction cone of eq. 9; 0: box only).
template <int NI = 4>
using WrenchQP = BoxQP<6, NI>;

// TorqueLimitQP: the nearest acceleration to a_cmd within lb <= a <= ub, -tau_max <= B a + nle <= tau_max
// and, with NI = N + 1, the tool-speed row g_v^T a <= h_v. Always solved by PIQP (closed_form = false).
template <int NI>
class TorqueLimitQP : public BoxQP<N, NI> {
  static_assert(NI == N || NI == N + 1, "TorqueLimitQP has N torque rows, plus one with the speed row");
  using Base = BoxQP<N, NI>;

 public:
  explicit TorqueLimitQP(int max_iter = 50, double eps_abs = 1e-7, double eps_rel = 1e-7, int as_iter = 8)
      : Base(max_iter, eps_abs, eps_rel, as_iter) {
    this->two_sided = true;
    this->closed_form = false;
    this->H.setIdentity();
  }

  // TorqueLimitQP.project: c = -a_cmd, x_l/x_u = lb/ub (written directly, as the Python does), the torque
  // rows G = B, h = -+tau_max - nle, and the speed row (a null speed_row gives a NaN row, as the Python's
  // None); then solve().
  bool project(const Vec7& a_cmd, const Vec7& lb, const Vec7& ub, const Mat7& B, const Vec7& nle,
               const Vec7& tau_max, const Vec7* speed_row = nullptr, double speed_bound = 0.0) {
    this->c = -a_cmd;
    this->x_l = lb;
    this->x_u = ub;
    this->G.template topRows<N>() = B;
    this->h_l.template head<N>() = -tau_max - nle;
    this->h_u.template head<N>() = tau_max - nle;
    if constexpr (NI > N) {
      if (speed_row)
        this->G.row(NI - 1) = speed_row->transpose();
      else
        this->G.row(NI - 1).setConstant(std::numeric_limits<double>::quiet_NaN());
      this->h_u[NI - 1] = speed_bound;
    }
    return this->solve();
  }
};

using TorqueLimitQP7 = TorqueLimitQP<N>;           // torque rows only
using TorqueLimitQP7Speed = TorqueLimitQP<N + 1>;  // torque rows and the speed row

}  // namespace a3cqp
