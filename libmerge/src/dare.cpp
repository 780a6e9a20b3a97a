#include <pwmerge/dare.h>

#include <pwmerge/consensus.h>
#include <pwmerge/error.h>

#include "sparsified.h"

namespace pwmerge {

Eigen::MatrixXd dare_drop(const Eigen::MatrixXd& x, double density, const CounterStream& stream, Eigen::Index* kept, Rescale rescale) {
  PWM_ASSERT(density > 0 && density <= 1);
  if (density == 1) {
    if (kept) *kept = x.size();
    return x;
  }
  return keep_with_probability(x, stream, [density](Eigen::Index, Eigen::Index) { return density; }, rescale, kept);
}

namespace {
auto drop_step(const MergeOptions& o) {
  return [&o](const Eigen::MatrixXd& x, const CounterStream& stream, Eigen::Index* kept) {
    return dare_drop(x, *o.density, stream, kept, *o.rescale);
  };
}
}  // namespace

Eigen::MatrixXd dare_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return sparsified_sum(in, *o.seed, drop_step(o), diagnostics);
}

Eigen::MatrixXd dare_ties_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return sparsified_consensus(in, *o.seed, drop_step(o),
                              *o.sign_method == SignMethod::kMass ? Election::kUnweightedMass : Election::kUnweightedCount, Divisor::kCount,
                              diagnostics);
}

}  // namespace pwmerge
