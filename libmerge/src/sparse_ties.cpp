#include "sparse_ties.h"

#include "magnitude_order.h"
#include "sparse_matrix.h"

#include <pwmerge/error.h>

#include <algorithm>
#include <cmath>

namespace pwmerge {

using detail::SparseMatrix;

Eigen::MatrixXd sparse_ties_merge(const std::vector<ExpertFactors>& experts, double density, SignMethod sign, TiesStats* stats) {
  PWM_ASSERT(!experts.empty() && density > 0 && density <= 1);
  const Eigen::Index rows = experts.front().b.rows(), cols = experts.front().a.cols(), numel = rows * cols;
  const auto keep = static_cast<Eigen::Index>(std::floor(density * static_cast<double>(numel)));
  std::vector<SparseMatrix> trimmed;
  for (const auto& e : experts) {
    const Eigen::MatrixXd dense = e.b * e.a;
    const detail::MagnitudeBand band(dense, 0, keep);  // the same strict order as ties_merge
    std::vector<SparseMatrix::Entry> entries;
    entries.reserve(static_cast<std::size_t>(keep));
    for (Eigen::Index j = 0; j < cols; ++j)
      for (Eigen::Index i = 0; i < rows; ++i)
        if (const double v = dense(i, j); v != 0 && band.contains(i, j, std::abs(v))) entries.push_back({i, j, v});
    trimmed.push_back(SparseMatrix::from_entries(rows, cols, entries));
  }
  // Election over the union pattern: the sum of the kept values (mass) or of their signs.
  auto ballot = [&](std::size_t t) { return sign == SignMethod::kMass ? trimmed[t].plus_zero() : trimmed[t].signs(); };
  SparseMatrix votes = ballot(0);
  for (std::size_t t = 1; t < trimmed.size(); ++t) votes = votes.plus(ballot(t));

  const auto starts = votes.column_starts();
  const auto vote_rows = votes.row_indices();
  const auto vote_values = votes.values();
  std::vector<double> agree_sum(vote_values.size(), 0.0);
  std::vector<int> agree_count(vote_values.size(), 0);
  std::vector<unsigned char> seen_sign(vote_values.size(), 0);  // bit 1: positive, bit 2: negative
  for (const auto& t : trimmed) {
    const auto t_starts = t.column_starts();
    const auto t_rows = t.row_indices();
    const auto t_values = t.values();
    for (Eigen::Index j = 0; j < cols; ++j) {
      std::int64_t at = starts[static_cast<std::size_t>(j)];
      for (std::int64_t k = t_starts[static_cast<std::size_t>(j)]; k < t_starts[static_cast<std::size_t>(j) + 1]; ++k) {
        // Both columns are sorted and the union pattern contains every entry of t.
        while (vote_rows[static_cast<std::size_t>(at)] != t_rows[static_cast<std::size_t>(k)]) ++at;
        const double v = t_values[static_cast<std::size_t>(k)];
        const auto slot = static_cast<std::size_t>(at);
        seen_sign[slot] |= v > 0 ? 1 : 2;
        const bool elected_positive = vote_values[slot] >= 0;  // a zero sum elects +1
        if ((v > 0) == elected_positive) {
          agree_sum[slot] += v;
          agree_count[slot] += 1;
        }
      }
    }
  }
  Eigen::MatrixXd merged = Eigen::MatrixXd::Zero(rows, cols);
  Eigen::Index touched = 0, conflicts = 0, nonzero = 0;
  for (Eigen::Index j = 0; j < cols; ++j)
    for (std::int64_t k = starts[static_cast<std::size_t>(j)]; k < starts[static_cast<std::size_t>(j) + 1]; ++k) {
      const auto slot = static_cast<std::size_t>(k);
      if (!seen_sign[slot]) continue;
      ++touched;
      conflicts += seen_sign[slot] == 3;
      if (agree_count[slot] > 0) {
        merged(vote_rows[slot], j) = agree_sum[slot] / agree_count[slot];
        ++nonzero;
      }
    }
  if (stats) *stats = TiesStats::from_counts(keep, numel, touched, conflicts, nonzero);
  return merged;
}

}  // namespace pwmerge
