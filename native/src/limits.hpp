// The controller's safety limits (paper section III-B), mirroring services/controller/limits.py:
//
// - JointAccelerationLimit (QP 24a, box): the q-ddot bounds from joint position, velocity and
//   acceleration limits by the viability method of Del Prete, RA-L 2018 (paper ref. [26]).
// - FrictionCone (QP 24b, 4 rows in contact): the linearized friction cone of eq. 9 on the world wrench.
// - ToolSpeedLimit (command of eq. 4, 1 row when it binds): the bound on the tool tip's speed.
// - project_into_box_and_row, scale_into_bounds: the command of eq. 4 brought within the box (and row).
//
// The arithmetic follows the Python op for op (the same operands, the same order, NaN propagated as
// numpy's maximum / minimum / clip do), so that every comparison takes the same branch. Sums over
// joints run left to right. All storage is fixed-size; no method allocates.
// Build without floating-point contraction (-ffp-contract=off where FMA is enabled, e.g. -march=native):
// a fused a * b + c rounds once where numpy's element-wise ufuncs round twice.
#pragma once

#include <algorithm>
#include <array>
#include <cmath>

#include "types.hpp"

namespace a3cqp {

namespace limits_detail {

// np.maximum / np.minimum of two scalars: NaN if either is NaN.
inline double np_maximum(double a, double b) { return (a >= b || std::isnan(a)) ? a : b; }
inline double np_minimum(double a, double b) { return (a <= b || std::isnan(a)) ? a : b; }
// np.clip(x, lo, hi) = minimum(maximum(x, lo), hi).
inline double np_clip(double x, double lo, double hi) { return np_minimum(np_maximum(x, lo), hi); }

}  // namespace limits_detail

// JointAccelerationLimit of limits.py: acceleration bounds that keep every sampled state within the joint
// limits (Del Prete, RA-L 2018), the box of QP 24a.
//
// With the next state q+ = q + dt dq + dt^2/2 qdd and dq+ = dq + dt qdd, four bound families:
//   position    : q_min <= q+ <= q_max
//   velocity    : |dq+| <= dq_max
//   viability   : from (q+, dq+) the joint can still stop before the limit with |qdd| <= qdd_max
//   acceleration: |qdd| <= qdd_max
// merged in priority order acceleration > velocity > viability > position, each lower family clipped to
// the interval of the higher ones.
//
// Mirrored form: side 0 is the joint, side 1 the joint seen with q -> -q, so that every family is an
// upper bound U (2 x N): ub = U[0], lb = -U[1].
class JointAccelerationLimit {
 public:
  using Side = Eigen::Matrix<double, 2, N, Eigen::RowMajor>;  // row 0: the joint, row 1: mirrored
  enum class Path { None, Fast, Velocity, Full };

  JointAccelerationLimit(const Vec7& q_min, const Vec7& q_max, const Vec7& dq_max, const Vec7& ddq_max,
                         double dt)
      : q_min_(q_min), q_max_(q_max), dq_max_(dq_max), ddq_max_(ddq_max), dt_(dt) {
    for (int j = 0; j < N; ++j) {
      lim_(0, j) = q_max(j);
      lim_(1, j) = -q_min(j);
      a_(0, j) = a_(1, j) = ddq_max(j);
      v_dt_(0, j) = v_dt_(1, j) = dq_max(j) / dt;
    }
    for (int s = 0; s < 2; ++s) {
      for (int j = 0; j < N; ++j) {
        a_dt2_(s, j) = a_(s, j) * dt * dt;
        two_a_(s, j) = 2.0 * a_(s, j);
        neg_a_rev_(s, j) = -a_(1 - s, j);
      }
    }
    k_pos_ = 2.0 / (dt * dt);
    inv_2dt2_ = 1.0 / (2.0 * dt * dt);
    four_dt2_ = 4.0 * dt * dt;
    two_dt_ = 2.0 * dt;
    neg_dt_ = -dt;
    // Fast path: farther than D from both limits and |dq| < dq_max - dt qdd_max, the bounds are the
    // acceleration limits. D = (dq_max + dt a)^2 / (2 a) + dt dq_max + dt^2 a (+1e-9).
    for (int j = 0; j < N; ++j) {
      const double a = ddq_max(j), v = dq_max(j);
      const double w = v + dt * a;
      const double d_safe = w * w / (2.0 * a) + dt * v + dt * dt * a + 1e-9;
      const double lo = q_min(j) + d_safe, hi = q_max(j) - d_safe;
      fast_v_(j) = v - dt * a;
      // the test as |[q; dq] - mid| < half (is_fast)
      fast_mid_(0, j) = 0.5 * (lo + hi);
      fast_mid_(1, j) = 0.0;
      fast_half_(0, j) = 0.5 * (hi - lo);
      fast_half_(1, j) = fast_v_(j);
      // the velocity path's |dq| bound
      vel_v_(j) = fast_v_(j) + dt * ddq_max(j);
    }
    lb.setZero();
    ub.setZero();
    U.setZero();
  }

  // inequalities(ctx): the box of QP 24a at the measured state (q, dq) into lb, ub; `unchanged` while
  // the fast path holds (the box stays +-qdd_max).
  void evaluate(const Vec7& q, const Vec7& dq) {
    const bool was_fast = fast_path;
    bounds(q, dq);
    unchanged = was_fast && fast_path;
  }

  // bounds(q, dq): (lb, ub) of qdd for the state (q, dq) by the fast, velocity or full path.
  void bounds(const Vec7& q, const Vec7& dq) {
    using limits_detail::np_maximum;
    using limits_detail::np_minimum;
    if (is_fast(q, dq)) {
      if (!fast_path) {  // lb, ub already hold +-qdd_max when the last call was fast too
        ub = ddq_max_;
        lb = -ddq_max_;
      }
      fast_path = true;
      path = Path::Fast;
      return;
    }
    fast_path = false;
    // Velocity path: as far from the limits, |dq| <= dq_max: the velocity family merged with the
    // acceleration limits (the |.| values of is_fast).
    if (velocity_path) {
      int count = 0;
      for (int j = 0; j < N; ++j) {
        count += (t_(0, j) < fast_half_(0, j)) ? 1 : 0;
        count += (t_(1, j) <= vel_v_(j)) ? 1 : 0;
      }
      if (count == 2 * N) {
        for (int s = 0; s < 2; ++s) {
          const double sign = s == 0 ? 1.0 : -1.0;
          for (int j = 0; j < N; ++j) {
            const double DQ = sign * dq(j);
            double v1 = v_dt_(s, j) - DQ / dt_;  // velocity
            v1 = np_maximum(v1, neg_a_rev_(s, j));  // merged with the acceleration limits
            v1 = np_minimum(v1, a_(s, j));
            U(s, j) = v1;
          }
        }
        for (int j = 0; j < N; ++j) {
          ub(j) = U(0, j);
          lb(j) = -U(1, j);
        }
        path = Path::Velocity;
        return;
      }
    }
    path = Path::Full;
    Side DQ, LQ, V1, V2, V3;
    for (int s = 0; s < 2; ++s) {
      const double sign = s == 0 ? 1.0 : -1.0;
      for (int j = 0; j < N; ++j) {
        const double Qs = sign * q(j);
        DQ(s, j) = sign * dq(j);
        const double Qn = dt_ * DQ(s, j) + Qs;  // Q + dt DQ
        LQ(s, j) = lim_(s, j) - Qn;
        V1(s, j) = v_dt_(s, j) - DQ(s, j) / dt_;  // velocity
        V3(s, j) = LQ(s, j) * k_pos_;  // position of the next sample
      }
    }
    viability_into(DQ, LQ, V2);  // viability
    // Priority merge: V <- min(max(V, -U[::-1]), U), starting from the acceleration limits.
    U = a_;
    for (Side* V : {&V1, &V2, &V3}) {
      Side NU;
      for (int s = 0; s < 2; ++s)
        for (int j = 0; j < N; ++j) NU(s, j) = -U(1 - s, j);
      for (int s = 0; s < 2; ++s) {
        for (int j = 0; j < N; ++j) {
          double v = np_maximum((*V)(s, j), NU(s, j));
          (*V)(s, j) = np_minimum(v, U(s, j));
        }
      }
      U = *V;
    }
    for (int j = 0; j < N; ++j) {
      ub(j) = U(0, j);
      lb(j) = -U(1, j);
    }
  }

  // is_fast: q_lo < q < q_hi and |dq| < v of the fast path, as |[q; dq] - mid| < half.
  bool is_fast(const Vec7& q, const Vec7& dq) {
    int count = 0;
    for (int j = 0; j < N; ++j) {
      t_(0, j) = std::fabs(q(j) - fast_mid_(0, j));
      t_(1, j) = std::fabs(dq(j) - fast_mid_(1, j));
      count += (t_(0, j) < fast_half_(0, j)) ? 1 : 0;
      count += (t_(1, j) < fast_half_(1, j)) ? 1 : 0;
    }
    return count == 2 * N;
  }

  // is_viable: per joint, inside the limits and able to stop before them.
  Eigen::Matrix<bool, N, 1> is_viable(const Vec7& q, const Vec7& dq, double tol = 1e-9) const {
    Eigen::Matrix<bool, N, 1> ok;
    for (int j = 0; j < N; ++j) {
      const bool inside = (q(j) >= q_min_(j) - tol) && (q(j) <= q_max_(j) + tol) &&
                          (std::fabs(dq(j)) <= dq_max_(j) + tol);
      const bool up = (dq(j) <= 0) || (dq(j) * dq(j) <= 2 * ddq_max_(j) * (q_max_(j) - q(j)) + tol);
      const bool down = (dq(j) >= 0) || (dq(j) * dq(j) <= 2 * ddq_max_(j) * (q(j) - q_min_(j)) + tol);
      ok(j) = inside && up && down;
    }
    return ok;
  }

  Vec7 lb, ub;               // the box of QP 24a
  Side U;                    // the merged upper bounds of the last velocity / full path (mirrored)
  bool unchanged = false;    // was_fast && fast_path (evaluate)
  bool fast_path = false;    // the last bounds() took the fast path
  bool velocity_path = true; // the velocity path is enabled
  Path path = Path::None;    // which path the last bounds() took

 private:
  // _viability_into: upper bound of the viability family on the mirrored state (Del Prete's closed
  // form): the largest qdd with (dq + dt qdd)^2 <= 2 a (LQ - dt^2/2 qdd), and at least -dq/dt:
  //   stop = dq / -dt,  b = 2 dt dq + a dt^2,  c = dq^2 - 2 a LQ,  delta = b^2 - 4 dt^2 c,
  //   root = (sqrt(max(delta, 0)) - b) / (2 dt^2)  (-inf where delta < 0),  out = max(root, stop).
  void viability_into(const Side& DQ, const Side& LQ, Side& out) const {
    using limits_detail::np_maximum;
    for (int s = 0; s < 2; ++s) {
      for (int j = 0; j < N; ++j) {
        const double dq = DQ(s, j);
        const double S = dq / neg_dt_;
        const double B = two_dt_ * dq + a_dt2_(s, j);
        const double C = dq * dq - two_a_(s, j) * LQ(s, j);
        const double D = B * B - four_dt2_ * C;
        double r = std::sqrt(np_maximum(D, 0.0));
        r -= B;
        r *= inv_2dt2_;
        if (D < 0.0) r = -kInf;  // no real root: only the 'stop' value, as in Del Prete's code
        out(s, j) = np_maximum(r, S);
      }
    }
  }

  Vec7 q_min_, q_max_, dq_max_, ddq_max_;
  double dt_;
  Side lim_, a_, v_dt_, a_dt2_, two_a_, neg_a_rev_;
  double k_pos_, inv_2dt2_, four_dt2_, two_dt_, neg_dt_;
  Vec7 fast_v_, vel_v_;
  Side fast_mid_, fast_half_;
  Side t_;  // |[q; dq] - mid| of the last is_fast
};

// FrictionCone of limits.py: eq. 9, U(mu) f <= 0, the 4-face pyramid of a single contact point.
// In the local contact frame (tcp axes, normal = local z, pressing direction s = +-1 along it):
//   +-f_x^L - mu s f_z^L <= 0,   +-f_y^L - mu s f_z^L <= 0,
// on the world wrench with f^L = R^T f (eq. 2): G f <= h = 0, G = [U_L R^T, 0].
class FrictionCone {
 public:
  explicit FrictionCone(double mu_) : mu(mu_) {
    G.setZero();
    h.setZero();
  }

  // update(R, True, normal_sign): the rows of the contact along the tool's z.
  void update(const Mat3& R, double normal_sign) {
    const double m = -mu * normal_sign;
    const double Uc[4][3] = {{1.0, 0.0, m}, {-1.0, 0.0, m}, {0.0, 1.0, m}, {0.0, -1.0, m}};
    for (int i = 0; i < 4; ++i) {
      for (int j = 0; j < 3; ++j) {  // (U R^T)_ij = sum_k U_ik R_jk
        G(i, j) = Uc[i][0] * R(j, 0) + Uc[i][1] * R(j, 1) + Uc[i][2] * R(j, 2);
      }
      for (int j = 3; j < 6; ++j) G(i, j) = 0.0;
    }
    h.setZero();
  }

  double mu;
  Eigen::Matrix<double, 4, 6> G;
  Eigen::Matrix<double, 4, 1> h;
};

// ToolSpeedLimit of limits.py: the tool tip's linear speed held below v_lim.
// With a the commanded joint acceleration of eq. 4 and a_ext the one the operator's push adds, the tool
// tip's next velocity is v+ = v + dt (J_p (a + a_ext) + (Jdot dq)_p). When ||v+|| > v_lim, one row bounds
// its component along u = v+ / ||v+||:
//   dt u^T J_p a <= max(v_lim, u^T v - dt a_brake) - u^T (v + dt (J_p a_ext + (Jdot dq)_p)).
class ToolSpeedLimit {
 public:
  ToolSpeedLimit(double v_lim_, double a_brake_, double dt_) : v_lim(v_lim_), a_brake(a_brake_), dt(dt_) {
    row.setZero();
    v_next_.setZero();
    drift_.setZero();
  }

  // exceeded: predicts v+ for a; true when its norm exceeds v_lim (then bound() gives the row).
  bool exceeded(const Vec6& xdot, const Mat67& J, const Vec6& Jdqd, const Vec7& a, const Vec7& a_ext) {
    for (int i = 0; i < 3; ++i) {
      double d = 0.0, v = 0.0;
      for (int j = 0; j < N; ++j) {
        d += J(i, j) * a_ext(j);
        v += J(i, j) * a(j);
      }
      d += Jdqd(i);
      d *= dt;
      d += xdot(i);
      drift_(i) = d;  // v+ at a = 0
      v *= dt;
      v += d;
      v_next_(i) = v;
    }
    return dot3(v_next_, v_next_) > v_lim * v_lim;
  }

  // bound: after exceeded() returned true, fills row (row^T a <= bound) and returns its upper bound.
  double bound(const Vec6& xdot, const Mat67& J) {
    const double inv = 1.0 / std::sqrt(dot3(v_next_, v_next_));
    Vec3 u;
    for (int i = 0; i < 3; ++i) u(i) = v_next_(i) * inv;
    for (int j = 0; j < N; ++j) {
      double r = 0.0;
      for (int i = 0; i < 3; ++i) r += u(i) * J(i, j);
      row(j) = r * dt;
    }
    Vec3 v;
    for (int i = 0; i < 3; ++i) v(i) = xdot(i);
    const double brake = dot3(u, v) - dt * a_brake;
    const double target = brake > v_lim ? brake : v_lim;  // Python's max(v_lim, brake)
    return target - dot3(u, drift_);
  }

  double v_lim, a_brake, dt;
  Vec7 row;

 private:
  static double dot3(const Vec3& x, const Vec3& y) {
    double s = 0.0;
    for (int i = 0; i < 3; ++i) s += x(i) * y(i);
    return s;
  }

  Vec3 v_next_, drift_;
};

// project_into_box_and_row of limits.py: the nearest a' to a (itself in the box) with lo <= a' <= hi and
// row^T a' <= bound, into a. By the KKT conditions a' = clip(a - lam row, lo, hi) for the lam >= 0 where
// row^T a' = bound; phi(lam) = row^T a'(lam) is piecewise linear, non-increasing and convex, its kinks
// (coordinate i reaching its bound at lam_i) are walked in order of (lam_i, row_i^2). Returns false when
// even the largest lam leaves the row unmet (a' is then the box corner that brakes the most).
inline bool project_into_box_and_row(Vec7& a, const Vec7& lo, const Vec7& hi, const Vec7& row, double bound) {
  double phi = 0.0;
  for (int i = 0; i < N; ++i) phi += row(i) * a(i);
  if (phi <= bound) return true;
  struct Stop {
    double lam, g2;
  };
  std::array<Stop, N> stops;  // (lam_i, row_i^2) of the coordinates that move, then (inf, inf)
  stops.fill(Stop{kInf, kInf});
  int n_stops = 0;
  double slope = 0.0;
  for (int i = 0; i < N; ++i) {
    const double gi = row(i);
    if (gi != 0.0) {
      const double lam_i = gi > 0.0 ? (a(i) - lo(i)) / gi : (a(i) - hi(i)) / gi;
      if (lam_i > 0.0) {
        stops[n_stops++] = Stop{lam_i, gi * gi};
        slope += gi * gi;
      }
    }
  }
  // Python's sort of the (lam_i, row_i^2) tuples; the (inf, inf) padding sorts last (or ties with equal
  // values), so the first n_stops entries are the sorted stops
  std::sort(stops.begin(), stops.end(), [](const Stop& x, const Stop& y) {
    return x.lam < y.lam || (x.lam == y.lam && x.g2 < y.g2);
  });
  double lam = 0.0;
  bool met = false;
  int k = 0;
  for (; k < n_stops; ++k) {
    const double phi_i = phi - slope * (stops[k].lam - lam);
    if (phi_i <= bound) {
      lam = lam + (phi - bound) / slope;
      met = true;
      break;
    }
    phi = phi_i;
    lam = stops[k].lam;
    slope = slope - stops[k].g2;
  }
  if (k == n_stops) lam = n_stops > 0 ? stops[n_stops - 1].lam : 0.0;
  for (int i = 0; i < N; ++i) a(i) = limits_detail::np_clip(a(i) - lam * row(i), lo(i), hi(i));
  return met;
}

// scale_into_bounds of limits.py: the commanded acceleration qdd within [lo, hi] without touching its
// nullspace part: qdd = a_n + a_r, a_r = B^-1 J^T Lambda J qdd (JTpinv = Lambda J B^-1, eq. 12), a_n the
// rest; out = a_n + s a_r with the largest s in [0, 1] that meets the bounds on the joints a_n meets
// them on, then clipped to [lo, hi].
inline void scale_into_bounds(const Vec7& qdd, const Vec7& lo, const Vec7& hi, const Mat67& J,
                              const Mat67& JTpinv, Vec7& out) {
  using limits_detail::np_maximum;
  using limits_detail::np_minimum;
  Vec6 t6;
  for (int k = 0; k < 6; ++k) {
    double s = 0.0;
    for (int j = 0; j < N; ++j) s += J(k, j) * qdd(j);
    t6(k) = s;
  }
  Vec7 a_r, a_n;
  for (int i = 0; i < N; ++i) {
    double s = 0.0;
    for (int k = 0; k < 6; ++k) s += JTpinv(k, i) * t6(k);
    a_r(i) = s;  // B^-1 J^T Lambda (J qdd)
    a_n(i) = qdd(i) - s;
  }
  // share = room / a_r: < 0 where a_n alone is out of bounds, inf or nan where a_r = 0; only shares >= 0
  // count
  bool any = false;
  double share_min = 0.0;
  for (int i = 0; i < N; ++i) {
    const double room = a_r(i) > 0.0 ? hi(i) - a_n(i) : lo(i) - a_n(i);
    const double share = room / a_r(i);
    if (share >= 0.0) {
      share_min = any ? np_minimum(share_min, share) : share;
      any = true;
    }
  }
  const double scale = any ? (share_min < 1.0 ? share_min : 1.0) : 1.0;  // Python's min(1.0, share)
  for (int i = 0; i < N; ++i) {
    double o = a_r(i) * scale;
    o += a_n(i);
    o = np_maximum(o, lo(i));
    out(i) = np_minimum(o, hi(i));
  }
}

}  // namespace a3cqp
