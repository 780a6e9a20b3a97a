#include <pwmerge/nuslerp.h>

#include <pwmerge/error.h>

#include <algorithm>
#include <cmath>
#include <string>

namespace pwmerge {

Eigen::MatrixXd nuslerp(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, std::string_view module, Json* diagnostics) {
  PWM_ASSERT(v0.rows() == v1.rows() && v0.cols() == v1.cols() && t >= 0 && t <= 1);
  const double n0 = v0.norm(), n1 = v1.norm();
  if (n0 == 0 || n1 == 0)
    throw_tensor_error(ErrorCategory::kUnsupported, "", std::string(module),
                       std::string("nuslerp: expert ") + (n0 == 0 ? "0" : "1") + " of this module has a zero update, so the angle is undefined");
  const double theta = std::acos(std::clamp((v0.array() * v1.array()).sum() / (n0 * n1), -1.0, 1.0));
  const double s = std::sin(theta);
  if (diagnostics) *diagnostics = {{"theta", theta}};
  if (std::abs(s) < 1e-8) return (1 - t) * v0 + t * v1;
  return (std::sin((1 - t) * theta) / s) * v0 + (std::sin(t * theta) / s) * v1;
}

Eigen::MatrixXd nuslerp_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  if (in.tensors.size() != 2)
    throw_tensor_error(ErrorCategory::kUnsupported, "", std::string(in.module),
                       "nuslerp interpolates two experts' updates; " + std::to_string(in.tensors.size()) + " adapt this module");
  return nuslerp(in.tensors[0], in.tensors[1], *o.t, in.module, diagnostics);
}

}  // namespace pwmerge
