#include <pwmerge/slerp.h>

#include <pwmerge/error.h>

#include <cmath>
#include <string>

namespace pwmerge {

Eigen::MatrixXd slerp(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, std::string_view module, Json* diagnostics) {
  PWM_ASSERT(v0.rows() == v1.rows() && v0.cols() == v1.cols() && t >= 0 && t <= 1);
  const double n0 = v0.norm(), n1 = v1.norm();
  if (n0 == 0 || n1 == 0)
    throw_tensor_error(ErrorCategory::kUnsupported, "", std::string(module),
                       std::string("slerp: the full weight of expert ") + (n0 == 0 ? "0" : "1") + " is zero, so its direction is undefined");
  const double d = (v0.array() * v1.array()).sum() / (n0 * n1);
  if (std::abs(d) > 0.9995) {
    if (diagnostics) *diagnostics = {{"cosine", d}, {"interpolation", "linear"}};
    return (1 - t) * v0 + t * v1;
  }
  const double theta = std::acos(d), s = std::sin(theta);
  if (diagnostics) *diagnostics = {{"cosine", d}, {"interpolation", "spherical"}};
  return (std::sin((1 - t) * theta) / s) * v0 + (std::sin(t * theta) / s) * v1;
}

Eigen::MatrixXd slerp_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  PWM_ASSERT(in.base_weight != nullptr);
  const Eigen::MatrixXd& w0 = *in.base_weight;
  Eigen::MatrixXd v[2] = {w0, w0};
  for (std::size_t i = 0; i < in.tensors.size(); ++i) {
    PWM_ASSERT(in.experts[i] < 2);
    v[in.experts[i]] += in.tensors[i];
  }
  return slerp(v[0], v[1], *o.t, in.module, diagnostics) - w0;
}

}  // namespace pwmerge
