#include <pwmerge/operators.h>

#include <pwmerge/error.h>

#include <cmath>
#include <numeric>
#include <sstream>

namespace pwmerge {

const char* method_name(MergeMethod method) {
  switch (method) {
    case MergeMethod::kWA: return "wa";
    case MergeMethod::kTA: return "ta";
  }
  return "?";
}

std::optional<MergeMethod> parse_method(const std::string& name) {
  if (name == "wa") return MergeMethod::kWA;
  if (name == "ta") return MergeMethod::kTA;
  return std::nullopt;
}

bool MergeOptions::is_valid(std::size_t expert_count, std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  if (!std::isfinite(lambda)) return fail("lambda = " + std::to_string(lambda) + ", violated constraint: lambda is finite");
  if (!weights.empty()) {
    if (weights.size() != expert_count)
      return fail("weights has " + std::to_string(weights.size()) + " values, violated constraint: one weight per expert (" +
                  std::to_string(expert_count) + ")");
    for (std::size_t i = 0; i < weights.size(); ++i)
      if (!std::isfinite(weights[i]))
        return fail("weights[" + std::to_string(i) + "] = " + std::to_string(weights[i]) + ", violated constraint: finite");
    if (method == MergeMethod::kWA && std::accumulate(weights.begin(), weights.end(), 0.0) == 0.0)
      return fail("sum of weights = 0, violated constraint: WA divides by the sum of the weights, which must not be 0");
  }
  if (expert_count == 0) return fail("experts = 0, violated constraint: at least one expert");
  return true;
}

std::vector<double> expert_coefficients(const MergeOptions& options, std::size_t expert_count) {
  std::string error;
  PWM_ASSERT(options.is_valid(expert_count, &error));
  std::vector<double> w = options.weights.empty() ? std::vector<double>(expert_count, 1.0) : options.weights;
  const double denominator = options.method == MergeMethod::kWA ? std::accumulate(w.begin(), w.end(), 0.0) : 1.0;
  for (auto& c : w) c = options.lambda * c / denominator;
  return w;
}

Eigen::MatrixXd linear_merge(const std::vector<Eigen::MatrixXd>& cores, const std::vector<double>& coefficient_of) {
  PWM_ASSERT(!cores.empty() && cores.size() == coefficient_of.size());
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(cores.front().rows(), cores.front().cols());
  for (std::size_t i = 0; i < cores.size(); ++i) merged += coefficient_of[i] * cores[i];
  return merged;
}

}  // namespace pwmerge
