// della and della-ties: the reference's hand-worked cases (operators-more.md section 4, after
// the DELLA paper's rank_magnitude and mergekit's della_magprune): the keep probabilities per
// row and their tie rule, the window check, the 1/p rescale on a real mask (found by searching
// the seed), the weighted election with weight normalisation, and the statistics of the drop
// (the keep rate of each rank matches its probability).
#include "merge/bank_fixture.h"

#include <pwmerge/counter_rng.h>
#include <pwmerge/della.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge::test {
namespace {

TEST(Della, KeepProbabilitiesRiseLinearlyWithTheMagnitudeRank) {
  const Eigen::MatrixXd p = della_keep_probabilities(mat({{0.1, -0.4, 0.3, 0.2}}), 0.5, 0.1);
  const Eigen::MatrixXd expected = mat({{0.4, 0.6, 0.4 + 0.2 * 2 / 3, 0.4 + 0.2 / 3}});
  EXPECT_LT((p - expected).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_NEAR(p.mean(), 0.5, 1e-15);
  // Equal magnitudes: the lower column index ranks lower. One column: p = d.
  EXPECT_LT((della_keep_probabilities(mat({{1, -1, 1}}), 0.5, 0.1) - mat({{0.4, 0.5, 0.6}})).cwiseAbs().maxCoeff(), 1e-15);
  EXPECT_EQ(della_keep_probabilities(mat({{3}, {-1}}), 0.4, 0.2), mat({{0.4}, {0.4}}));
}

TEST(Della, WindowMustStayInsideTheUnitInterval) {
  EXPECT_EQ(della_window_problem(0.5, 0.15), "");
  EXPECT_EQ(della_window_problem(1.0, 0.15), "");  // density 1 draws nothing
  EXPECT_EQ(della_window_problem(0.9, 0.1),
            "epsilon = 0.1 with density = 0.9: density - epsilon and density + epsilon must both lie in (0, 1) (or density = 1)");
  EXPECT_NE(della_window_problem(0.1, 0.1), "");
  MergeOptions o;
  o.method = MergeMethod::kDella;
  o.density = 0.9;
  std::string error;
  EXPECT_FALSE(o.is_valid(2, &error));  // with the default epsilon 0.15
  EXPECT_EQ(error.rfind("epsilon = 0.15 with density = 0.9", 0), 0u) << error;
  o.density.reset();
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_EQ(error, "density: della has no default, a value is needed");
}

TEST(Della, SurvivorsAreRescaledByTheirOwnProbability) {
  const Eigen::MatrixXd row = mat({{0.1, -0.4, 0.3, 0.2}});
  const Eigen::MatrixXd p = della_keep_probabilities(row, 0.5, 0.1);
  // The seed whose draws keep exactly the first two entries of expert 0 of module "m".
  std::uint64_t seed = 0;
  for (; seed < 100000; ++seed) {
    const CounterStream s(seed, "m", 0, 0);
    bool match = true;
    for (int j = 0; j < 4; ++j) match = match && (s.uniform(static_cast<std::uint64_t>(j)) < p(0, j)) == (j < 2);
    if (match) break;
  }
  ASSERT_LT(seed, 100000u);
  const Eigen::MatrixXd dropped = della_drop(row, 0.5, 0.1, CounterStream(seed, "m", 0, 0));
  EXPECT_LT((dropped - mat({{0.25, -0.4 / 0.6, 0, 0}})).cwiseAbs().maxCoeff(), 1e-15);
  // mergekit's L1 rescale: ||row||_1 / ||kept||_1 = 1.0 / 0.5.
  const Eigen::MatrixXd l1 = della_drop(row, 0.5, 0.1, CounterStream(seed, "m", 0, 0), nullptr, Rescale::kL1);
  EXPECT_LT((l1 - mat({{0.2, -0.8, 0, 0}})).cwiseAbs().maxCoeff(), 1e-15);
  MergeOptions o;
  o.method = MergeMethod::kDella;
  o.density = 0.5;
  o.epsilon = 0.1;
  o.seed = seed;
  EXPECT_EQ(merge_matrices(o, {row}, {3.0}, "m"), 3.0 * dropped);
}

TEST(Della, TiesVariantDividesByTheAgreeingWeights) {
  const Eigen::MatrixXd p = mat({{3, -2}, {1, 4}}), q = mat({{-1, 3}, {2, -5}});
  MergeOptions o;
  o.method = MergeMethod::kDellaTies;
  o.density = 1.0;
  const Eigen::MatrixXd merged = merge_matrices(o, {p, q}, {1.0, 2.0});
  EXPECT_LT((merged - mat({{3, 3}, {5.0 / 3, -5}})).cwiseAbs().maxCoeff(), 1e-15);
  o.method = MergeMethod::kDella;
  EXPECT_EQ(merge_matrices(o, {p, q}, {1.0, 2.0}), p + 2.0 * q);  // density 1: task arithmetic
}

TEST(Della, KeepRateOfEachRankMatchesItsProbability) {
  // 2000 rows of 5 distinct magnitudes in a shuffled order: rank r is kept with p_r.
  const Eigen::Index rows = 2000, cols = 5;
  Eigen::MatrixXd x(rows, cols);
  for (Eigen::Index i = 0; i < rows; ++i)
    for (Eigen::Index j = 0; j < cols; ++j) x(i, j) = static_cast<double>(1 + (j + i) % cols) * (j % 2 ? -1 : 1);
  const double d = 0.5, eps = 0.15;
  const Eigen::MatrixXd dropped = della_drop(x, d, eps, CounterStream(11, "m", 0, 1));
  for (int rank = 0; rank < cols; ++rank) {
    const double p = d - eps + 2 * eps * rank / (cols - 1);
    double kept = 0;
    for (Eigen::Index i = 0; i < rows; ++i)
      for (Eigen::Index j = 0; j < cols; ++j)
        if (std::abs(x(i, j)) == rank + 1 && dropped(i, j) != 0) {
          ++kept;
          ASSERT_EQ(dropped(i, j), x(i, j) / p);
        }
    EXPECT_NEAR(kept / rows, p, 4 * std::sqrt(p * (1 - p) / rows)) << rank;
  }
}

}  // namespace
}  // namespace pwmerge::test
