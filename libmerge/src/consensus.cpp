#include <pwmerge/consensus.h>

#include <pwmerge/error.h>

namespace pwmerge {

namespace {

Eigen::MatrixXd zeros(Eigen::Index rows, Eigen::Index cols) { return Eigen::MatrixXd::Zero(rows, cols); }

// One column of one expert, x[0, rows), into the accumulators of that column (null where the
// merge keeps none). Each side's sum gains +0 where its sign was not cast: a sum that starts at
// +0 never becomes -0 in round-to-nearest, so adding +0 leaves it bit for bit as it was, and the
// loops have no branch on the entries. Counts are doubles (exact far beyond any K) so that every
// array is of one type and the loops vectorise.
struct ColumnSums {
  double* mass;
  double *up_sum, *down_sum, *up_count, *down_count;
  double *up_weight, *down_weight;
};

template <bool kWeighted>
inline void accumulate_as(const double* __restrict x, Eigen::Index rows, double weight, const ColumnSums& c) {
  double* __restrict up_sum = c.up_sum;
  double* __restrict down_sum = c.down_sum;
  double* __restrict up_count = c.up_count;
  double* __restrict down_count = c.down_count;
  for (Eigen::Index i = 0; i < rows; ++i) {
    const double contribution = weight * x[i];  // w_t X_t
    const double ballot = kWeighted ? contribution : x[i];
    const bool up = ballot > 0, down = ballot < 0;
    up_sum[i] += up ? contribution : 0.0;
    down_sum[i] += down ? contribution : 0.0;
    up_count[i] += up ? 1.0 : 0.0;
    down_count[i] += down ? 1.0 : 0.0;
  }
  if (double* __restrict mass = c.mass)
    for (Eigen::Index i = 0; i < rows; ++i) mass[i] += kWeighted ? weight * x[i] : x[i];
  if (c.up_weight) {
    double* __restrict up_weight = c.up_weight;
    double* __restrict down_weight = c.down_weight;
    for (Eigen::Index i = 0; i < rows; ++i) {
      const double ballot = kWeighted ? weight * x[i] : x[i];
      up_weight[i] += ballot > 0 ? weight : 0.0;
      down_weight[i] += ballot < 0 ? weight : 0.0;
    }
  }
}

// Compiled for AVX-512, AVX2 and the baseline and picked at load time (target_clones): every
// operation is element by element and none is contracted (this file is built with
// -ffp-contract=off), so every version gives the same bits.
__attribute__((target_clones("avx512f", "avx2", "default"))) void accumulate(const double* x, Eigen::Index rows, double weight,
                                                                             bool weighted, const ColumnSums& c) {
  if (weighted)
    accumulate_as<true>(x, rows, weight, c);
  else
    accumulate_as<false>(x, rows, weight, c);
}

}  // namespace

ConsensusMerge::ConsensusMerge(Eigen::Index rows, Eigen::Index cols, Election election, Divisor divisor)
    : election_(election), divisor_(divisor) {
  if (election_ != Election::kUnweightedCount) mass_ = zeros(rows, cols);
  for (Side* side : {&positive_, &negative_}) {
    side->sum = zeros(rows, cols);
    side->count = zeros(rows, cols);
    if (divisor_ == Divisor::kAgreeingWeights) side->weight = zeros(rows, cols);
  }
}

void ConsensusMerge::add(const Eigen::MatrixXd& x, double weight) {
  PWM_ASSERT(x.rows() == positive_.sum.rows() && x.cols() == positive_.sum.cols());
  for (Eigen::Index j = 0; j < x.cols(); ++j) add_column(j, x.col(j).data(), weight);
}

void ConsensusMerge::add_column(Eigen::Index j, const double* x, double weight) {
  PWM_ASSERT(j >= 0 && j < positive_.sum.cols());
  auto column = [j](Eigen::MatrixXd& m) { return m.size() ? m.col(j).data() : nullptr; };
  const ColumnSums sums{column(mass_),          column(positive_.sum),   column(negative_.sum), column(positive_.count),
                        column(negative_.count), column(positive_.weight), column(negative_.weight)};
  accumulate(x, positive_.sum.rows(), weight, election_ == Election::kWeighted, sums);
}

Eigen::MatrixXd ConsensusMerge::result(ConsensusCounts* counts) const {
  const Eigen::Index rows = positive_.sum.rows(), cols = positive_.sum.cols();
  Eigen::MatrixXd merged = zeros(rows, cols);
  ConsensusCounts c;
  for (Eigen::Index i = 0; i < merged.size(); ++i) {
    const double up_count = positive_.count.data()[i], down_count = negative_.count.data()[i];
    if (up_count == 0 && down_count == 0) continue;
    ++c.touched;
    c.conflicts += up_count > 0 && down_count > 0;
    // A zero sum (of ballots, or of their signs) elects +1.
    const bool elected_up = election_ == Election::kUnweightedCount ? up_count - down_count >= 0 : mass_.data()[i] >= 0;
    const Side& side = elected_up ? positive_ : negative_;
    const double agree = side.count.data()[i];
    if (agree == 0) continue;
    double sum = side.sum.data()[i];
    switch (divisor_) {
      case Divisor::kCount: sum /= agree; break;
      case Divisor::kAgreeingWeights: sum /= side.weight.data()[i] != 0 ? side.weight.data()[i] : 1.0; break;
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
  for (std::size_t t = 0; t < sparse.size(); ++t) merge.add(sparse[t], weights[t]);
  return merge.result(counts);
}

}  // namespace pwmerge
