// Force control's contact state, pressing directions and force loop: the FC task of eq. 20-21 in L
// (mirrors services/controller/tasks.py, ContactForceTask, and services/controller/contact.py).
#pragma once

#include <algorithm>
#include <array>
#include <cmath>

#include "types.hpp"

namespace a3cqp {

struct ContactForceParams {  // set from the configuration, as StepParams
  double contact_force = 0.0;    // |f_env^L_i| above it: the tool touches along axis i
  Vec6 default_sign = Vec6::Zero();
  bool friction_aware = false;   // a tangential reaction inside the friction cone is friction
  double mu = 0.0;
  double ki_dt = 0.0;            // k_i dt of the force loop (0: open loop)
  Vec6 damping = Vec6::Zero();   // c_f per local axis, along the pressed axes only
  bool press_walls = false;      // the axes without a default sign follow the contact
  double ki_max_speed = 0.0;     // the force loop runs only while |xdot^L| <= it (translations; 0: always)
  double guard_speed = 0.0;      // the guarded move along the pressed translations (0: off)
  double guard_damping = 0.0;
};

class ContactForce {
 public:
  explicit ContactForce(const ContactForceParams& p) : p_(p) {
    guarded_ = p.guard_speed > 0.0 && p.guard_damping > 0.0;
    damped_ = (p.damping.array() != 0.0).any() || guarded_;
    for (int i = 0; i < 6; ++i) {
      guard_speed_(i) = i < 3 ? p.guard_speed : kInf;
      still_(i) = i < 3 ? p.ki_max_speed : kInf;
      follows_contact_[i] = p.default_sign(i) == 0.0 && p.press_walls;
    }
    reset();
    in_contact.fill(false);
    share.setZero();
    f_ctc_L.setZero();
    abs_.setZero();
  }

  void reset() {
    sign = p_.default_sign;
    correction.setZero();
  }

  // The touching axes (|f_env^L| > contact_force) and |f_env^L| (services.controller.contact.touching).
  bool touching(const Vec6& f_env_L) {
    bool any = false;
    for (int i = 0; i < 6; ++i) {
      abs_(i) = std::abs(f_env_L(i));
      in_contact[i] = abs_(i) > p_.contact_force;
      any = any || in_contact[i];
    }
    return any;
  }

  // f_ctc^L = s * (f_d^L + correction) - |s| (c_f xdot^L + guard drag) of this step (eq. 20 in L).
  const Vec6& update_local(const Vec6& f_env_L, const Vec6& f_d_L, const Vec6& xdot_L) {
    if (touching(f_env_L)) {
      for (int i = 0; i < 6; ++i) {
        if (in_contact[i] && follows_contact_[i]) sign(i) = f_env_L(i) > 0.0 ? -1.0 : (f_env_L(i) < 0.0 ? 1.0 : 0.0);
      }
      if (p_.friction_aware) {  // services.controller.contact.tangential_friction
        const double normal = std::abs(f_env_L(2));
        if (normal > p_.contact_force) {
          const double cone = p_.mu * normal;
          for (int t = 0; t < 2; ++t) {
            const double a = std::abs(f_env_L(t));
            if (p_.contact_force < a && a <= cone) sign(t) = 0.0;
          }
        }
      }
    }
    if (p_.ki_dt != 0.0) {
      integrate(f_d_L, xdot_L);
      f_ctc_L = sign.cwiseProduct(f_d_L + correction);
    } else {
      f_ctc_L = sign.cwiseProduct(f_d_L);
    }
    if (damped_) {
      Vec6 drag = p_.damping.cwiseProduct(xdot_L);
      if (guarded_) {
        for (int i = 0; i < 6; ++i) {
          double ex = std::max(std::abs(xdot_L(i)) - guard_speed_(i), 0.0) * p_.guard_damping;
          drag(i) += std::copysign(ex, xdot_L(i));
        }
      }
      f_ctc_L -= drag.cwiseProduct(sign.cwiseAbs());
    }
    return f_ctc_L;
  }

  Vec6 sign;                       // the pressing direction per local axis
  Vec6 correction;                 // the force loop's integral [N, N m]
  Vec6 share;                      // w3^L, set with the weights
  Vec6 f_ctc_L;
  std::array<bool, 6> in_contact;

 private:
  // correction += k_i dt (f_d - |f_env|) on the axes FC owns alone, in contact, f_d > 0, standing;
  // elsewhere it leaks back to 0 at the same rate; held within +-f_d.
  void integrate(const Vec6& f_d_L, const Vec6& xdot_L) {
    const bool still = p_.ki_max_speed > 0.0;
    for (int i = 0; i < 6; ++i) {
      bool on = share(i) >= 1.0 && in_contact[i] && f_d_L(i) > 0.0;
      if (still) on = on && std::abs(xdot_L(i)) <= still_(i);
      double err = on ? f_d_L(i) - abs_(i) : -correction(i);
      correction(i) += err * p_.ki_dt;
      correction(i) = std::max(std::min(correction(i), f_d_L(i)), -f_d_L(i));
    }
  }

  ContactForceParams p_;
  bool guarded_ = false, damped_ = false;
  Vec6 guard_speed_, still_, abs_;
  std::array<bool, 6> follows_contact_{};
};

}  // namespace a3cqp
