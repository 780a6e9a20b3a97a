// dare and dare-ties: the reference's hand-worked cases (operators-more.md section 1, after
// PEFT's merge_utils.random_pruning / dare_linear / dare_ties), realised with real masks: the
// test searches for the seed whose draws give the mask of the hand-worked case. Then the
// degenerate cases (density 1 is task arithmetic and ties without a trim) and the statistics
// of the drop: kept fraction within 4 sigma of density, every value 0 or x/d, the mean over
// seeds tending to the expert, masks of two experts uncorrelated.
#include "merge/bank_fixture.h"

#include <pwmerge/counter_rng.h>
#include <pwmerge/dare.h>
#include <pwmerge/nonlinear_operators.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge::test {
namespace {

// Entry i of a 2 x 2 matrix is kept by `stream` at density d iff u(i) < d (row-major i).
Eigen::MatrixXd mask_of(const CounterStream& stream, double density) {
  Eigen::MatrixXd m(2, 2);
  for (int i = 0; i < 4; ++i) m(i / 2, i % 2) = stream.uniform(static_cast<std::uint64_t>(i)) < density ? 1 : 0;
  return m;
}

// The first seed whose draws for experts 0..K-1 of module "m" in Core Space give `masks`.
std::uint64_t seed_with_masks(const std::vector<Eigen::MatrixXd>& masks, double density) {
  for (std::uint64_t seed = 0; seed < 100000; ++seed) {
    bool all = true;
    for (std::size_t t = 0; t < masks.size() && all; ++t) all = mask_of(CounterStream(seed, "m", t, 0), density) == masks[t];
    if (all) return seed;
  }
  ADD_FAILURE() << "no seed below 100000 gives the masks";
  return 0;
}

MergeOptions dare(MergeMethod method, double density, std::uint64_t seed) {
  MergeOptions o;
  o.method = method;
  o.density = density;
  o.seed = seed;
  return o;
}

TEST(Dare, DropsAndRescalesByTheInverseDensity) {
  const Eigen::MatrixXd tau = mat({{2, -4}, {6, 8}});
  const std::uint64_t seed = seed_with_masks({mat({{1, 0}, {1, 0}})}, 0.5);
  Eigen::Index kept = 0;
  EXPECT_EQ(dare_drop(tau, 0.5, CounterStream(seed, "m", 0, 0), &kept), mat({{4, 0}, {12, 0}}));
  EXPECT_EQ(kept, 2);
  // Through the operator: one expert, weight 1.
  EXPECT_EQ(merge_matrices(dare(MergeMethod::kDare, 0.5, seed), {tau}, {1.0}, "m"), mat({{4, 0}, {12, 0}}));
  EXPECT_EQ(merge_matrices(dare(MergeMethod::kDare, 0.5, seed), {tau}, {-2.0}, "m"), mat({{-8, 0}, {-24, 0}}));
  // mergekit's L1 rescale: ||tau||_1 / ||kept||_1 = 20 / 8 = 2.5; and no rescale at all.
  EXPECT_EQ(dare_drop(tau, 0.5, CounterStream(seed, "m", 0, 0), nullptr, Rescale::kL1), mat({{5, 0}, {15, 0}}));
  EXPECT_EQ(dare_drop(tau, 0.5, CounterStream(seed, "m", 0, 0), nullptr, Rescale::kNone), mat({{2, 0}, {6, 0}}));
  MergeOptions l1 = dare(MergeMethod::kDare, 0.5, seed);
  l1.rescale = Rescale::kL1;
  EXPECT_EQ(merge_matrices(l1, {tau}, {1.0}, "m"), mat({{5, 0}, {15, 0}}));
  // Norms below 1e-7 skip the L1 rescale (mergekit's guard).
  EXPECT_EQ(dare_drop(1e-9 * tau, 0.5, CounterStream(seed, "m", 0, 0), nullptr, Rescale::kL1), 1e-9 * mat({{2, 0}, {6, 0}}));
}

TEST(Dare, TiesVariantElectsOnTheUnweightedDroppedValuesAndAveragesByCount) {
  const Eigen::MatrixXd tau = mat({{2, -4}, {6, 8}}), other = mat({{1, 3}, {-2, 1}});
  const std::uint64_t seed = seed_with_masks({mat({{1, 0}, {1, 0}}), mat({{1, 1}, {1, 0}})}, 0.5);
  EXPECT_EQ(merge_matrices(dare(MergeMethod::kDareTies, 0.5, seed), {tau, other}, {1.0, 1.0}, "m"), mat({{3, 6}, {12, 0}}));
  // density 1, P and Q of the reference's section 3: PEFT's dare_ties.
  const Eigen::MatrixXd p = mat({{3, -2}, {1, 4}}), q = mat({{-1, 3}, {2, -5}});
  EXPECT_EQ(merge_matrices(dare(MergeMethod::kDareTies, 1.0, 0), {p, q}, {1.0, 1.0}, "m"), mat({{3, 3}, {1.5, -5}}));
  // w = (1, -1): agreement is tested on the unweighted signs, the weighted values averaged.
  EXPECT_EQ(merge_matrices(dare(MergeMethod::kDareTies, 1.0, 0), {p, q}, {1.0, -1.0}, "m"), mat({{3, -3}, {-0.5, 5}}));
}

TEST(Dare, DensityOneDrawsNothing) {
  const Eigen::MatrixXd a = random_matrix(6, 5, 1), b = random_matrix(6, 5, 2);
  for (const std::uint64_t seed : {0u, 7u}) {
    EXPECT_EQ(merge_matrices(dare(MergeMethod::kDare, 1.0, seed), {a, b}, {2.0, -1.0}, "m"), 2.0 * a - 1.0 * b);
    MergeOptions ties;
    ties.method = MergeMethod::kTIES;
    ties.density = 1.0;
    EXPECT_EQ(merge_matrices(dare(MergeMethod::kDareTies, 1.0, seed), {a, b}, {1.0, 1.0}, "m"), merge_matrices(ties, {a, b}, {1.0, 1.0}, "m"));
  }
}

TEST(Dare, KeptFractionValuesAndSeedMeanFollowTheDefinition) {
  const Eigen::Index rows = 100, cols = 100;
  const double n = static_cast<double>(rows * cols);
  Eigen::MatrixXd x(rows, cols);
  for (Eigen::Index i = 0; i < x.size(); ++i) x(i / cols, i % cols) = 1.0 + static_cast<double>(i % 7);
  for (const double d : {0.3, 0.7}) {
    const Eigen::MatrixXd dropped = dare_drop(x, d, CounterStream(3, "m", 0, 0));
    const double kept = static_cast<double>((dropped.array() != 0).count());
    EXPECT_NEAR(kept / n, d, 4 * std::sqrt(d * (1 - d) / n)) << d;
    for (Eigen::Index i = 0; i < x.size(); ++i) {
      const double v = dropped(i / cols, i % cols), expected = x(i / cols, i % cols) / d;
      ASSERT_TRUE(v == 0 || v == expected) << i;
    }
  }
  // The mean over S seeds of one entry tends to x: error <= 5 |x| sqrt((1 - d) / (d S)).
  const double d = 0.3, value = 2.5;
  const int seeds = 4000;
  const Eigen::MatrixXd one = Eigen::MatrixXd::Constant(1, 1, value);
  double mean = 0;
  for (int s = 0; s < seeds; ++s) mean += dare_drop(one, d, CounterStream(static_cast<std::uint64_t>(s), "m", 0, 0))(0, 0) / seeds;
  EXPECT_NEAR(mean, value, 5 * value * std::sqrt((1 - d) / (d * seeds)));
  // Two experts' masks (and two seeds') are uncorrelated: |phi| <= 4 / sqrt(N).
  auto phi = [&](const CounterStream& s1, const CounterStream& s2) {
    const Eigen::ArrayXXd m1 = (dare_drop(x, d, s1).array() != 0).cast<double>(), m2 = (dare_drop(x, d, s2).array() != 0).cast<double>();
    const double p1 = m1.mean(), p2 = m2.mean();
    return ((m1 * m2).mean() - p1 * p2) / std::sqrt(p1 * (1 - p1) * p2 * (1 - p2));
  };
  EXPECT_LE(std::abs(phi(CounterStream(0, "m", 0, 0), CounterStream(0, "m", 1, 0))), 4 / std::sqrt(n));
  EXPECT_LE(std::abs(phi(CounterStream(0, "m", 0, 0), CounterStream(1, "m", 0, 0))), 4 / std::sqrt(n));
  EXPECT_LE(std::abs(phi(CounterStream(0, "m", 0, 0), CounterStream(0, "m", 0, 1))), 4 / std::sqrt(n));
}

TEST(Dare, OptionsTakeTheMethodsDefaultsAndRefuseWhatItDoesNotTake) {
  MergeOptions o;
  o.method = MergeMethod::kDare;
  std::string error;
  ASSERT_TRUE(o.is_valid(2, &error)) << error;
  EXPECT_EQ(*o.resolved().density, 0.7);  // dare's own default, not ties' 0.2
  EXPECT_EQ(*o.resolved().seed, 0u);
  o.sign_method = SignMethod::kCount;
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_EQ(error, "sign_method given with method dare: dare takes no sign_method");
  MergeOptions ties;
  ties.method = MergeMethod::kTIES;
  ties.seed = 1;
  EXPECT_FALSE(ties.is_valid(2, &error));
  EXPECT_EQ(error, "seed given with method ties: ties takes no seed");
}

}  // namespace
}  // namespace pwmerge::test
