// Task weights (paper section III-A): the law's "off" made off, and the blend toward the safe
// weights while the agents are stale (mirrors services/controller/weights.py).
#pragma once

#include <algorithm>

#include "types.hpp"

namespace a3cqp {

// max(w - off_level, 0) renormalized per axis (weights.task_activation).
inline Mat63 task_activation(const Mat63& w, double off_level) {
  Mat63 a = (w.array() - off_level * (1.0 + 1e-9)).cwiseMax(0.0).matrix();
  for (int i = 0; i < 6; ++i) {
    const double sum = a(i, 0) + a(i, 1) + a(i, 2);
    a.row(i) /= sum;
  }
  return a;
}

inline Mat63 safe_weights() {
  Mat63 w = Mat63::Zero();
  w.col(0).setOnes();
  return w;
}

// beta in [0, 1], the share of the safe weights (IK everywhere, f_d = 0): it ramps toward 1 while
// the agents' output is missing or stale and back toward 0 while it is fresh, 0 -> 1 in tau seconds
// (weights.WeightBlender).
class WeightBlender {
 public:
  WeightBlender(double dt, double tau) : rate_(dt / tau) { reset(); }

  void reset() {
    beta = 1.0;
    last_w_ = safe_weights();
    last_fd_.setZero();
  }

  // One control period: the agents' output (nullptr: none) and whether it is fresh.
  void step(const Mat63* w, const Vec6* f_d, bool fresh) {
    if (w != nullptr && fresh) {
      last_w_ = *w;
      last_fd_ = *f_d;
      beta = std::max(0.0, beta - rate_);
    } else {
      beta = std::min(1.0, beta + rate_);
    }
    if (beta == 0.0) {
      weights_L = last_w_;
      f_d_L = last_fd_;
    } else {
      weights_L = last_w_ * (1.0 - beta);
      weights_L.col(0).array() += beta;
      f_d_L = last_fd_ * (1.0 - beta);
    }
  }

  double beta = 1.0;
  Mat63 weights_L = safe_weights();
  Vec6 f_d_L = Vec6::Zero();

 private:
  double rate_;
  Mat63 last_w_;
  Vec6 last_fd_;
};

}  // namespace a3cqp
