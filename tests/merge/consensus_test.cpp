// ConsensusMerge, the sign election and disjoint combination of the TIES family, against the
// definition in consensus.h evaluated entry by entry: every ballot of the entry, the sign their
// sum (or their signs' sum) elects, a zero electing +1, then the agreeing contributions summed
// in expert order and divided as the divisor says. The class streams this in one pass with a
// sum per sign; the result must be the definition's bit for bit.
#include <pwmerge/consensus.h>

#include <gtest/gtest.h>

#include <bit>
#include <cstdint>
#include <random>
#include <vector>

namespace pwmerge::test {
namespace {

struct Reference {
  Eigen::MatrixXd merged;
  ConsensusCounts counts;
};

Reference by_definition(const std::vector<Eigen::MatrixXd>& x, const std::vector<double>& w, Election election, Divisor divisor) {
  Reference out{Eigen::MatrixXd::Zero(x.front().rows(), x.front().cols()), {}};
  for (Eigen::Index i = 0; i < out.merged.size(); ++i) {
    std::vector<double> ballots;
    for (std::size_t t = 0; t < x.size(); ++t) ballots.push_back(election == Election::kWeighted ? w[t] * x[t].data()[i] : x[t].data()[i]);
    double mass = 0;
    int sign_sum = 0;
    bool positive = false, negative = false;
    for (const double b : ballots) {
      mass += b;
      sign_sum += (b > 0) - (b < 0);
      positive |= b > 0;
      negative |= b < 0;
    }
    if (!positive && !negative) continue;
    ++out.counts.touched;
    out.counts.conflicts += positive && negative;
    const bool up = (election == Election::kUnweightedCount ? sign_sum : mass) >= 0;
    double sum = 0, weights = 0;
    int agree = 0;
    for (std::size_t t = 0; t < x.size(); ++t) {
      const double b = ballots[t];
      if (b == 0 || (b > 0) != up) continue;
      sum += w[t] * x[t].data()[i];
      weights += w[t];
      ++agree;
    }
    if (agree == 0) continue;
    if (divisor == Divisor::kCount) sum /= agree;
    if (divisor == Divisor::kAgreeingWeights) sum /= weights != 0 ? weights : 1.0;
    out.merged.data()[i] = sum;
    out.counts.nonzero += sum != 0;
  }
  return out;
}

// Five experts' 13 x 11 matrices: about half the entries zero (trimmed), the rest of either sign
// and spread magnitudes, with entries that cancel exactly (a zero mass, which elects +1) and
// entries no expert touches. Weights include a negative one and a zero.
std::vector<Eigen::MatrixXd> sparse_inputs() {
  std::mt19937_64 rng(5);
  std::normal_distribution<double> normal;
  std::vector<Eigen::MatrixXd> x(5, Eigen::MatrixXd::Zero(13, 11));
  for (auto& m : x)
    for (Eigen::Index i = 0; i < m.size(); ++i)
      if (rng() % 2) m.data()[i] = std::ldexp(normal(rng), static_cast<int>(rng() % 20) - 10);
  for (Eigen::Index i = 0; i < 13; ++i) {
    for (auto& m : x) m(i, 0) = m(i, 1) = m(i, 2) = 0;  // column 1 untouched
    x[0](i, 0) = 0.75, x[1](i, 0) = -0.75;               // cancel: zero mass
    x[2](i, 2) = 0.5, x[3](i, 2) = -0.25, x[4](i, 2) = -0.25;  // mass 0, one up against two down
  }
  return x;
}

TEST(ConsensusMerge, EqualsTheDefinitionBitForBitForEveryElectionAndDivisor) {
  const auto x = sparse_inputs();
  for (const std::vector<double>& w : {std::vector<double>(5, 1.0), std::vector<double>{0.3, -0.7, 1.9, 0.0, 0.45}}) {
    for (const Election election : {Election::kUnweightedMass, Election::kUnweightedCount, Election::kWeighted})
      for (const Divisor divisor : {Divisor::kCount, Divisor::kAgreeingWeights, Divisor::kNone}) {
        const Reference want = by_definition(x, w, election, divisor);
        ConsensusCounts counts;
        const Eigen::MatrixXd got = consensus_merge(x, w, election, divisor, &counts);
        for (Eigen::Index i = 0; i < got.size(); ++i)
          ASSERT_EQ(std::bit_cast<std::uint64_t>(got.data()[i]), std::bit_cast<std::uint64_t>(want.merged.data()[i]))
              << "entry " << i << ", election " << static_cast<int>(election) << ", divisor " << static_cast<int>(divisor);
        EXPECT_EQ(counts.touched, want.counts.touched);
        EXPECT_EQ(counts.conflicts, want.counts.conflicts);
        EXPECT_EQ(counts.nonzero, want.counts.nonzero);
      }
  }
  // The hand-made columns: the cancelling pair elects +1 and keeps 0.75 alone; one up against
  // two down with zero mass elects +1 (mass) but -1 (count).
  EXPECT_EQ(consensus_merge(x, std::vector<double>(5, 1.0), Election::kUnweightedMass, Divisor::kCount, nullptr)(3, 0), 0.75);
  EXPECT_EQ(consensus_merge(x, std::vector<double>(5, 1.0), Election::kUnweightedMass, Divisor::kCount, nullptr)(3, 2), 0.5);
  EXPECT_EQ(consensus_merge(x, std::vector<double>(5, 1.0), Election::kUnweightedCount, Divisor::kCount, nullptr)(3, 2), -0.25);
}

TEST(ConsensusMerge, ColumnsInAnyOrderGiveTheSameResult) {
  const auto x = sparse_inputs();
  const std::vector<double> w = {0.3, -0.7, 1.9, 0.0, 0.45};
  ConsensusMerge whole(13, 11, Election::kWeighted, Divisor::kAgreeingWeights), by_column(13, 11, Election::kWeighted, Divisor::kAgreeingWeights);
  for (std::size_t t = 0; t < x.size(); ++t) whole.add(x[t], w[t]);
  for (Eigen::Index j = 10; j >= 0; --j)  // columns backwards, every expert in order within each
    for (std::size_t t = 0; t < x.size(); ++t) by_column.add_column(j, x[t].col(j).data(), w[t]);
  EXPECT_EQ(whole.result(nullptr), by_column.result(nullptr));
}

}  // namespace
}  // namespace pwmerge::test
