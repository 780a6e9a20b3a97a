#include <pwmerge/magnitude_prune.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

namespace pwmerge {

Json MagnitudePruneStats::to_json() const {
  return {{"kept_fraction_per_expert", kept_fraction_per_expert}, {"output_nonzero_fraction", output_nonzero_fraction}};
}

Eigen::MatrixXd magnitude_prune_merge(const std::vector<Eigen::MatrixXd>& tensors, const std::vector<double>& weights, double density,
                                      MagnitudePruneStats* stats) {
  PWM_ASSERT(!tensors.empty() && weights.size() == tensors.size());
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(tensors.front().rows(), tensors.front().cols());
  for (std::size_t t = 0; t < tensors.size(); ++t) {
    PWM_ASSERT(tensors[t].rows() == merged.rows() && tensors[t].cols() == merged.cols());
    merged += weights[t] * magnitude_trim(tensors[t], density);
  }
  if (stats) {
    const Eigen::Index numel = merged.size();
    stats->kept_fraction_per_expert = static_cast<double>(magnitude_keep_count(density, numel)) / static_cast<double>(numel);
    stats->output_nonzero_fraction = static_cast<double>((merged.array() != 0).count()) / static_cast<double>(numel);
  }
  return merged;
}

Eigen::MatrixXd magnitude_prune_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  MagnitudePruneStats stats;
  Eigen::MatrixXd merged = magnitude_prune_merge(in.tensors, in.weights, *o.density, &stats);
  if (diagnostics) *diagnostics = stats.to_json();
  return merged;
}

}  // namespace pwmerge
