// Fixed-size Eigen types of the compiled controller step: the arm has 7 joints, the tool's wrench
// and twist 6 components. Fixed sizes keep every buffer on the object: the step never allocates.
#pragma once

#include <Eigen/Core>
#include <Eigen/Cholesky>
#include <limits>

namespace a3cqp {

constexpr int N = 7;  // joints (the controller checks the model's nv against it)

using Vec3 = Eigen::Matrix<double, 3, 1>;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Vec7 = Eigen::Matrix<double, N, 1>;
using Mat3 = Eigen::Matrix<double, 3, 3>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Mat7 = Eigen::Matrix<double, N, N>;
using Mat67 = Eigen::Matrix<double, 6, N>;
using Mat76 = Eigen::Matrix<double, N, 6>;
using Mat63 = Eigen::Matrix<double, 6, 3>;  // weights^L: rows = local axes, columns = (IK, AC, FC)

constexpr double kInf = std::numeric_limits<double>::infinity();

}  // namespace a3cqp
