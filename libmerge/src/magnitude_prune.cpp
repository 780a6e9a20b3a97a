#include <pwmerge/magnitude_prune.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

#include "core_matrices.h"

namespace pwmerge {

Json MagnitudePruneStats::to_json() const {
  return {{"kept_fraction_per_expert", kept_fraction_per_expert}, {"output_nonzero_fraction", output_nonzero_fraction}};
}

namespace {
template <typename Matrices>
Eigen::MatrixXd magnitude_prune_of(Matrices& matrices, const std::vector<double>& weights, double density, MagnitudePruneStats* stats) {
  PWM_ASSERT(weights.size() == matrices.size());
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(matrices.rows(), matrices.cols());
  for (std::size_t t = 0; t < matrices.size(); ++t) merged += weights[t] * magnitude_trim(matrices.whole(t), density);
  if (stats) {
    const Eigen::Index numel = merged.size();
    stats->kept_fraction_per_expert = static_cast<double>(magnitude_keep_count(density, numel)) / static_cast<double>(numel);
    stats->output_nonzero_fraction = static_cast<double>((merged.array() != 0).count()) / static_cast<double>(numel);
  }
  return merged;
}
}  // namespace

Eigen::MatrixXd magnitude_prune_merge(const std::vector<Eigen::MatrixXd>& tensors, const std::vector<double>& weights, double density,
                                      MagnitudePruneStats* stats) {
  detail::HeldMatrices held(tensors);
  return magnitude_prune_of(held, weights, density, stats);
}

Eigen::MatrixXd magnitude_prune_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  MagnitudePruneStats stats;
  Eigen::MatrixXd merged = visit_matrices(in, [&](auto& matrices) { return magnitude_prune_of(matrices, in.weights, *o.density, &stats); });
  if (diagnostics) *diagnostics = stats.to_json();
  return merged;
}

}  // namespace pwmerge
