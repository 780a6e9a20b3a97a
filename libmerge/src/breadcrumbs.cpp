#include <pwmerge/breadcrumbs.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

#include "sparsified.h"

#include <cmath>

namespace pwmerge {

std::pair<Eigen::Index, Eigen::Index> breadcrumbs_counts(double density, double gamma, Eigen::Index numel) {
  const Eigen::Index keep = magnitude_keep_count(density, numel);
  const Eigen::Index top = std::min(magnitude_keep_count(gamma, numel), numel - keep);
  return {keep, top};
}

Eigen::MatrixXd breadcrumbs_band(const Eigen::MatrixXd& x, double density, double gamma) {
  PWM_ASSERT(density > 0 && density <= 1 && gamma >= 0 && gamma < 1);
  const auto [keep, top] = breadcrumbs_counts(density, gamma, x.size());
  return magnitude_band(x, top, keep);
}

namespace {
// The band of each expert's matrix, the kept count its size.
auto band_step(const MergeOptions& o) {
  return [&o](const Eigen::MatrixXd& x, const CounterStream&, Eigen::Index* kept) {
    *kept = breadcrumbs_counts(*o.density, *o.gamma, x.size()).first;
    return breadcrumbs_band(x, *o.density, *o.gamma);
  };
}
}  // namespace

Eigen::MatrixXd breadcrumbs_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return sparsified_sum(in, 0, band_step(o), diagnostics);
}

Eigen::MatrixXd breadcrumbs_ties_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return sparsified_consensus(in, 0, band_step(o), Election::kWeighted, Divisor::kNone, diagnostics);
}

}  // namespace pwmerge
