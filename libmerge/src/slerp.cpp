#include <pwmerge/slerp.h>

#include <pwmerge/error.h>
#include <pwmerge/nuslerp.h>

#include <cmath>
#include <string>

namespace pwmerge {

Eigen::MatrixXd slerp(const Eigen::MatrixXd& v0, const Eigen::MatrixXd& v1, double t, std::string_view module, Json* diagnostics) {
  PWM_ASSERT(t >= 0 && t <= 1);
  const double d = nonzero_cosine(v0, v1, module, "slerp: the full weight of expert");
  const bool linear = std::abs(d) > 0.9995;
  if (diagnostics) *diagnostics = {{"cosine", d}, {"interpolation", linear ? "linear" : "spherical"}};
  return linear ? Eigen::MatrixXd((1 - t) * v0 + t * v1) : spherical_combination(v0, v1, t, std::acos(d));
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
