#include <pwmerge/consensus.h>

#include <pwmerge/error.h>

namespace pwmerge {

Eigen::MatrixXd consensus_merge(const std::vector<Eigen::MatrixXd>& sparse, const std::vector<double>& weights, Election election,
                                Divisor divisor, ConsensusCounts* counts) {
  PWM_ASSERT(!sparse.empty() && weights.size() == sparse.size());
  const Eigen::Index rows = sparse.front().rows(), cols = sparse.front().cols();
  for (const auto& x : sparse) PWM_ASSERT(x.rows() == rows && x.cols() == cols);
  const bool weighted = election == Election::kWeighted;
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(rows, cols);
  ConsensusCounts c;
  for (Eigen::Index j = 0; j < cols; ++j)
    for (Eigen::Index i = 0; i < rows; ++i) {
      // The value each expert votes with: X_t, or w_t X_t for the weighted election.
      auto ballot = [&](std::size_t t) { return weighted ? weights[t] * sparse[t](i, j) : sparse[t](i, j); };
      double mass = 0;
      int votes = 0;
      bool positive = false, negative = false;
      for (std::size_t t = 0; t < sparse.size(); ++t) {
        const double v = ballot(t);
        mass += v;
        votes += (v > 0) - (v < 0);
        positive = positive || v > 0;
        negative = negative || v < 0;
      }
      if (!positive && !negative) continue;
      ++c.touched;
      c.conflicts += positive && negative;
      const bool up = (election == Election::kUnweightedCount ? static_cast<double>(votes) : mass) >= 0;
      double sum = 0, agreeing_weight = 0;
      int agree = 0;
      for (std::size_t t = 0; t < sparse.size(); ++t) {
        const double v = ballot(t);
        if (v == 0 || (v > 0) != up) continue;
        sum += weighted ? v : weights[t] * v;
        agreeing_weight += weights[t];
        ++agree;
      }
      if (agree == 0) continue;
      switch (divisor) {
        case Divisor::kCount: sum /= agree; break;
        case Divisor::kAgreeingWeights: sum /= agreeing_weight != 0 ? agreeing_weight : 1.0; break;
        case Divisor::kNone: break;
      }
      merged(i, j) = sum;
      c.nonzero += sum != 0;
    }
  if (counts) *counts = c;
  return merged;
}

}  // namespace pwmerge
