#include <pwmerge/della.h>

#include <pwmerge/error.h>

#include "sparsified.h"

#include <algorithm>
#include <numeric>
#include <vector>

namespace pwmerge {

std::string della_window_problem(double density, double epsilon) {
  if (density == 1 || (density - epsilon > 0 && density + epsilon < 1)) return "";
  return "epsilon = " + number_text(epsilon) + " with density = " + number_text(density) +
         ": density - epsilon and density + epsilon must both lie in (0, 1) (or density = 1)";
}

Eigen::MatrixXd della_keep_probabilities(const Eigen::MatrixXd& x, double density, double epsilon) {
  const Eigen::Index n = x.cols();
  Eigen::MatrixXd p(x.rows(), n);
  std::vector<Eigen::Index> order(static_cast<std::size_t>(n));
  for (Eigen::Index i = 0; i < x.rows(); ++i) {
    if (n == 1) {
      p(i, 0) = density;
      continue;
    }
    std::iota(order.begin(), order.end(), Eigen::Index{0});
    std::sort(order.begin(), order.end(), [&](Eigen::Index a, Eigen::Index b) {
      const double ma = std::abs(x(i, a)), mb = std::abs(x(i, b));
      return ma != mb ? ma < mb : a < b;
    });
    for (Eigen::Index r = 0; r < n; ++r)
      p(i, order[static_cast<std::size_t>(r)]) =
          (density - epsilon) + 2 * epsilon * static_cast<double>(r) / static_cast<double>(n - 1);
  }
  return p;
}

Eigen::MatrixXd della_drop(const Eigen::MatrixXd& x, double density, double epsilon, const CounterStream& stream, Eigen::Index* kept,
                           Rescale rescale) {
  PWM_ASSERT(della_window_problem(density, epsilon).empty());
  if (density == 1) {
    if (kept) *kept = x.size();
    return x;
  }
  const Eigen::MatrixXd p = della_keep_probabilities(x, density, epsilon);
  return keep_with_probability(x, stream, [&p](Eigen::Index i, Eigen::Index j) { return p(i, j); }, rescale, kept);
}

namespace {
auto prune_step(const MergeOptions& o) {
  return [&o](const Eigen::MatrixXd& x, const CounterStream& stream, Eigen::Index* kept) {
    return della_drop(x, *o.density, *o.epsilon, stream, kept, *o.rescale);
  };
}
}  // namespace

Eigen::MatrixXd della_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return sparsified_sum(in, *o.seed, prune_step(o), diagnostics);
}

Eigen::MatrixXd della_ties_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return sparsified_consensus(in, *o.seed, prune_step(o), Election::kWeighted, Divisor::kAgreeingWeights, diagnostics);
}

}  // namespace pwmerge
