#include <pwmerge/model_stock.h>

#include <pwmerge/error.h>

#include <algorithm>
#include <cmath>
#include <string>

namespace pwmerge {

Eigen::MatrixXd model_stock_merge(const std::vector<Eigen::MatrixXd>& tensors, std::string_view module, Json* diagnostics) {
  const std::string name(module);
  const auto count = tensors.size();
  if (count < 2)
    throw_tensor_error(ErrorCategory::kUnsupported, "", name, "model-stock needs at least two experts adapting a module; " +
                                                                  std::to_string(count) + " adapt this one");
  std::vector<double> norms;
  for (std::size_t i = 0; i < count; ++i) {
    PWM_ASSERT(tensors[i].rows() == tensors[0].rows() && tensors[i].cols() == tensors[0].cols());
    norms.push_back(tensors[i].norm());
    if (norms.back() == 0)
      throw_tensor_error(ErrorCategory::kUnsupported, "", name,
                         "model-stock: expert " + std::to_string(i) + " of this module has a zero update, so its angle is undefined");
  }
  double cosine_sum = 0;
  for (std::size_t i = 0; i < count; ++i)
    for (std::size_t j = i + 1; j < count; ++j) cosine_sum += (tensors[i].array() * tensors[j].array()).sum() / (norms[i] * norms[j]);
  const double pairs = static_cast<double>(count * (count - 1) / 2);
  const double c = std::clamp(cosine_sum / pairs, -1.0, 1.0);
  const double k = static_cast<double>(count);
  const double denominator = 1 + (k - 1) * c;
  if (!(denominator > 1e-12))
    throw_tensor_error(ErrorCategory::kUnsupported, "", name,
                       "model-stock: the experts' unit updates sum to zero (mean cosine " + std::to_string(c) + "), so t is undefined");
  const double t = k * c / denominator;
  Eigen::MatrixXd mean = Eigen::MatrixXd::Zero(tensors[0].rows(), tensors[0].cols());
  for (const auto& x : tensors) mean += x;
  mean /= k;
  if (diagnostics) *diagnostics = {{"mean_cosine", c}, {"t", t}};
  return t * mean;
}

Eigen::MatrixXd model_stock_operator(const OperatorInput& in, const MergeOptions&, Json* diagnostics) {
  return model_stock_merge(in.tensors, in.module, diagnostics);
}

}  // namespace pwmerge
