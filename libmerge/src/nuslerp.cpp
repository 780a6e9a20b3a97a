#include <pwmerge/nuslerp.h>

#include <pwmerge/error.h>

#include <algorithm>
#include <cmath>
#include <string>

namespace pwmerge {

double nonzero_cosine(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, std::string_view module, std::string_view what) {
  PWM_ASSERT(v0.rows() == v1.rows() && v0.cols() == v1.cols());
  const double n0 = v0.norm(), n1 = v1.norm();
  if (n0 == 0 || n1 == 0)
    throw_tensor_error(ErrorCategory::kUnsupported, "", std::string(module),
                       std::string(what) + (n0 == 0 ? " 0" : " 1") + " of this module is zero, so its direction is undefined");
  return std::clamp((v0.array() * v1.array()).sum() / (n0 * n1), -1.0, 1.0);
}

Eigen::MatrixXd spherical_combination(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, double theta) {
  const double s = std::sin(theta);
  return (std::sin((1 - t) * theta) / s) * v0 + (std::sin(t * theta) / s) * v1;
}

Eigen::MatrixXd nuslerp(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, std::string_view module, Json* diagnostics) {
  PWM_ASSERT(t >= 0 && t <= 1);
  const double theta = std::acos(nonzero_cosine(v0, v1, module, "nuslerp: the update of expert"));
  if (diagnostics) *diagnostics = {{"theta", theta}};
  if (std::abs(std::sin(theta)) < 1e-8) return (1 - t) * v0 + t * v1;
  return spherical_combination(v0, v1, t, theta);
}

Eigen::MatrixXd nuslerp_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  if (in.tensors.size() != 2)
    throw_tensor_error(ErrorCategory::kUnsupported, "", std::string(in.module),
                       "nuslerp interpolates two experts' updates; " + std::to_string(in.tensors.size()) + " adapt this module");
  return nuslerp(in.tensors[0], in.tensors[1], *o.t, in.module, diagnostics);
}

}  // namespace pwmerge
