#include <pwmerge/consensus.h>

#include <pwmerge/error.h>

namespace pwmerge {

ConsensusMerge::ConsensusMerge(Eigen::Index rows, Eigen::Index cols, Election election, Divisor divisor)
    : election_(election),
      divisor_(divisor),
      mass_(Eigen::MatrixXd::Zero(rows, cols)),
      votes_(Eigen::MatrixXi::Zero(rows, cols)),
      signs_(decltype(signs_)::Zero(rows, cols)),
      sum_(Eigen::MatrixXd::Zero(rows, cols)),
      agreeing_weight_(Eigen::MatrixXd::Zero(rows, cols)),
      agreeing_(Eigen::MatrixXi::Zero(rows, cols)) {}

void ConsensusMerge::vote(const Eigen::MatrixXd& x, double weight) {
  PWM_ASSERT(x.rows() == mass_.rows() && x.cols() == mass_.cols());
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    const double v = ballot(x.data()[i], weight);
    mass_.data()[i] += v;
    votes_.data()[i] += (v > 0) - (v < 0);
    signs_.data()[i] |= static_cast<unsigned char>((v > 0 ? 1 : 0) | (v < 0 ? 2 : 0));
  }
}

void ConsensusMerge::agree(const Eigen::MatrixXd& x, double weight) {
  PWM_ASSERT(x.rows() == mass_.rows() && x.cols() == mass_.cols());
  const bool weighted = election_ == Election::kWeighted;
  for (Eigen::Index i = 0; i < x.size(); ++i) {
    const double v = ballot(x.data()[i], weight);
    const bool up = (election_ == Election::kUnweightedCount ? static_cast<double>(votes_.data()[i]) : mass_.data()[i]) >= 0;
    if (v == 0 || (v > 0) != up) continue;
    sum_.data()[i] += weighted ? v : weight * v;
    agreeing_weight_.data()[i] += weight;
    agreeing_.data()[i] += 1;
  }
}

Eigen::MatrixXd ConsensusMerge::result(ConsensusCounts* counts) const {
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(mass_.rows(), mass_.cols());
  ConsensusCounts c;
  for (Eigen::Index i = 0; i < merged.size(); ++i) {
    const unsigned char seen = signs_.data()[i];
    if (!seen) continue;
    ++c.touched;
    c.conflicts += seen == 3;
    const int agree = agreeing_.data()[i];
    if (agree == 0) continue;
    double sum = sum_.data()[i];
    switch (divisor_) {
      case Divisor::kCount: sum /= agree; break;
      case Divisor::kAgreeingWeights: sum /= agreeing_weight_.data()[i] != 0 ? agreeing_weight_.data()[i] : 1.0; break;
      case Divisor::kNone: break;
    }
    merged.data()[i] = sum;
    c.nonzero += sum != 0;
  }
  if (counts) *counts = c;
  return merged;
}

Eigen::MatrixXd consensus_merge(const std::vector<Eigen::MatrixXd>& sparse, const std::vector<double>& weights, Election election,
                                Divisor divisor, ConsensusCounts* counts) {
  PWM_ASSERT(!sparse.empty() && weights.size() == sparse.size());
  ConsensusMerge merge(sparse.front().rows(), sparse.front().cols(), election, divisor);
  for (std::size_t t = 0; t < sparse.size(); ++t) merge.vote(sparse[t], weights[t]);
  for (std::size_t t = 0; t < sparse.size(); ++t) merge.agree(sparse[t], weights[t]);
  return merge.result(counts);
}

}  // namespace pwmerge
