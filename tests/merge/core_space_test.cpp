// Core Space: exact reconstruction, linear merges equal to the dense sums, gauge invariance,
// and the sign convention that makes bases reproducible.
#include "util/test_util.h"

#include <pwmerge/core_space.h>
#include <pwmerge/error.h>
#include <pwmerge/operators.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
namespace {

std::vector<ExpertFactors> random_experts(Eigen::Index m, Eigen::Index n, const std::vector<Eigen::Index>& ranks, std::uint64_t seed) {
  std::vector<ExpertFactors> out;
  for (std::size_t t = 0; t < ranks.size(); ++t)
    out.push_back({random_matrix(m, ranks[t], seed + 2 * t), random_matrix(ranks[t], n, seed + 2 * t + 1)});
  return out;
}

double relative_error(const Eigen::MatrixXd& a, const Eigen::MatrixXd& b) { return (a - b).norm() / b.norm(); }

TEST(CoreSpace, ReconstructsEveryExpertToDoublePrecision) {
  // Heterogeneous ranks, m > R and n > R.
  const auto experts = random_experts(40, 56, {3, 5, 2}, 11);
  const CoreSpace space = build_core_space(experts);
  EXPECT_EQ(space.u_b.cols(), 10);
  EXPECT_EQ(space.v_a.cols(), 10);
  for (std::size_t t = 0; t < experts.size(); ++t)
    EXPECT_LT(relative_error(space.reconstruct_dense(space.cores[t]), experts[t].b * experts[t].a), 1e-10) << "expert " << t;
  // Orthonormal bases.
  EXPECT_LT((space.u_b.transpose() * space.u_b - Eigen::MatrixXd::Identity(10, 10)).norm(), 1e-12);
  EXPECT_LT((space.v_a.transpose() * space.v_a - Eigen::MatrixXd::Identity(10, 10)).norm(), 1e-12);
}

TEST(CoreSpace, StackWiderThanTheModuleStillReconstructs) {
  // R = 12 > m = 8: the basis is all of R^m (p = m) and reconstruction stays exact.
  const auto experts = random_experts(8, 30, {4, 4, 4}, 5);
  const CoreSpace space = build_core_space(experts);
  EXPECT_EQ(space.u_b.cols(), 8);
  EXPECT_EQ(space.v_a.cols(), 12);
  for (std::size_t t = 0; t < experts.size(); ++t)
    EXPECT_LT(relative_error(space.reconstruct_dense(space.cores[t]), experts[t].b * experts[t].a), 1e-10);
}

TEST(CoreSpace, RankDeficientStackReconstructs) {
  auto experts = random_experts(20, 24, {3, 3}, 7);
  experts[1].b = experts[0].b;  // identical B spans: the stacked B has rank 3, not 6
  const CoreSpace space = build_core_space(experts);
  for (std::size_t t = 0; t < experts.size(); ++t)
    EXPECT_LT(relative_error(space.reconstruct_dense(space.cores[t]), experts[t].b * experts[t].a), 1e-10);
}

TEST(CoreSpace, LinearMergesEqualTheDenseWeightedSums) {
  const auto experts = random_experts(30, 25, {4, 2, 3, 4}, 21);
  const CoreSpace space = build_core_space(experts);
  const std::vector<double> w = {0.5, -1.25, 2.0, 0.75};
  Eigen::MatrixXd dense = Eigen::MatrixXd::Zero(30, 25);
  for (std::size_t t = 0; t < experts.size(); ++t) dense += w[t] * experts[t].b * experts[t].a;
  EXPECT_LT(relative_error(space.reconstruct_dense(linear_merge(space.cores, w)), dense), 1e-10);
  const LowRankUpdate factors = space.reconstruct_factors(linear_merge(space.cores, w));
  EXPECT_LT(relative_error(factors.b * factors.a, dense), 1e-10);
}

TEST(CoreSpace, OneExpertAtWeightOneIsThatExpert) {
  const auto experts = random_experts(16, 12, {3, 3, 3}, 3);
  const CoreSpace space = build_core_space(experts);
  const Eigen::MatrixXd merged = space.reconstruct_dense(linear_merge(space.cores, {0.0, 1.0, 0.0}));
  EXPECT_LT(relative_error(merged, experts[1].b * experts[1].a), 1e-12);
}

TEST(CoreSpace, GaugeChangeOfTheFactorsChangesNothing) {
  // B G, G^-1 A describes the same update; a linear merge must not notice.
  auto experts = random_experts(18, 22, {3, 4}, 9);
  const CoreSpace before = build_core_space(experts);
  const Eigen::MatrixXd merged_before = before.reconstruct_dense(linear_merge(before.cores, {1.0, 0.5}));
  for (std::size_t t = 0; t < experts.size(); ++t) {
    const Eigen::Index r = experts[t].b.cols();
    const Eigen::MatrixXd g = random_matrix(r, r, 100 + t) + 3.0 * Eigen::MatrixXd::Identity(r, r);
    experts[t].b = experts[t].b * g;
    experts[t].a = g.inverse() * experts[t].a;
  }
  const CoreSpace after = build_core_space(experts);
  const Eigen::MatrixXd merged_after = after.reconstruct_dense(linear_merge(after.cores, {1.0, 0.5}));
  EXPECT_LT(relative_error(merged_after, merged_before), 1e-10);
}

TEST(CoreSpace, SignConventionMakesLargestEntryPositive) {
  Eigen::MatrixXd basis(3, 3);
  basis << -0.8, 0.5, 0.1,
            0.6, -0.5, 0.2,
            0.0, 0.0, -0.9;
  apply_sign_convention(basis);
  EXPECT_DOUBLE_EQ(basis(0, 0), 0.8);   // largest |.| was negative: flipped
  EXPECT_DOUBLE_EQ(basis(0, 1), 0.5);   // tie between rows 0 and 1: the lower index decides (0.5 > 0)
  EXPECT_DOUBLE_EQ(basis(1, 1), -0.5);
  EXPECT_DOUBLE_EQ(basis(2, 2), 0.9);
  // Applied to a computed basis: every column's largest-magnitude entry is positive.
  const auto experts = random_experts(25, 20, {5}, 1);
  const CoreSpace space = build_core_space(experts);
  for (Eigen::Index j = 0; j < space.u_b.cols(); ++j) {
    Eigen::Index i;
    space.u_b.col(j).cwiseAbs().maxCoeff(&i);
    EXPECT_GT(space.u_b(i, j), 0.0);
  }
}

TEST(CoreSpace, BasisIsReproducibleBitForBit) {
  const auto experts = random_experts(64, 48, {8, 8, 8}, 77);
  const CoreSpace a = build_core_space(experts), b = build_core_space(experts);
  EXPECT_TRUE((a.u_b.array() == b.u_b.array()).all());
  for (std::size_t t = 0; t < experts.size(); ++t) EXPECT_TRUE((a.cores[t].array() == b.cores[t].array()).all());
}

TEST(LowRank, TruncationMatchesEckartYoungAndReportsDroppedEnergy) {
  const Eigen::MatrixXd b = random_matrix(30, 6, 4), a = random_matrix(6, 20, 5);
  const Eigen::MatrixXd dense = b * a;
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(dense, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::VectorXd s = svd.singularValues();
  TruncationReport report;
  const LowRankUpdate t = truncate_update({b, a}, 3, &report);
  EXPECT_EQ(t.rank(), 3);
  const Eigen::MatrixXd best = svd.matrixU().leftCols(3) * s.head(3).asDiagonal() * svd.matrixV().leftCols(3).transpose();
  EXPECT_LT(relative_error(t.b * t.a, best), 1e-10);
  EXPECT_NEAR(report.dropped_energy_fraction, s.tail(s.size() - 3).squaredNorm() / s.squaredNorm(), 1e-12);
  // Keeping the full rank changes nothing and drops nothing.
  const LowRankUpdate full = truncate_update({b, a}, 6, &report);
  EXPECT_LT(relative_error(full.b * full.a, dense), 1e-10);
  EXPECT_LT(report.dropped_energy_fraction, 1e-20);
}

TEST(Operators, CoefficientsOfWaAndTa) {
  // lambda is applied by the compiler, never folded into the coefficients.
  MergeOptions wa;
  wa.method = MergeMethod::kWA;
  wa.lambdas = {2.0};
  EXPECT_EQ(expert_coefficients(wa, 4), (std::vector<double>{0.25, 0.25, 0.25, 0.25}));
  wa.weights = {1.0, 3.0};
  EXPECT_EQ(expert_coefficients(wa, 2), (std::vector<double>{0.25, 0.75}));
  MergeOptions ta;
  ta.method = MergeMethod::kTA;
  ta.weights = {1.0, 3.0};
  EXPECT_EQ(expert_coefficients(ta, 2), (std::vector<double>{1.0, 3.0}));
}

TEST(Operators, OptionsValidateThemselves) {
  std::string error;
  MergeOptions o;
  o.weights = {1.0, 2.0};
  EXPECT_FALSE(o.is_valid(3, &error));
  EXPECT_NE(error.find("one weight per expert"), std::string::npos) << error;
  o.weights = {1.0, -1.0};
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_NE(error.find("weights sum to 0"), std::string::npos) << error;
  o.method = MergeMethod::kTA;
  EXPECT_TRUE(o.is_valid(2, &error));  // TA does not divide
  o.lambdas = {0.5, std::numeric_limits<double>::infinity()};
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_NE(error.find("lambda"), std::string::npos);
  o.lambdas = {};
  EXPECT_FALSE(o.is_valid(2, &error));
  o.lambdas = {1.0};
  o.method = MergeMethod::kTIES;
  EXPECT_FALSE(o.is_valid(2, &error));  // weights only for the methods whose registry entry lists them
  EXPECT_NE(error.find("ties takes no weights"), std::string::npos) << error;
  o.weights.clear();
  o.density = 0;
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_NE(error.find("density"), std::string::npos);
  o.density = 1.0;
  o.common_fraction = 0.5;  // a parameter ties does not take is an error, not ignored
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_EQ(error, "common_fraction given with method ties: ties takes no common_fraction");
  o.density.reset();
  o.method = MergeMethod::kISOCTS;
  o.common_fraction = 1.5;
  EXPECT_FALSE(o.is_valid(2, &error));
  EXPECT_EQ(error, "common_fraction = 1.5: must be in (0, 1]");
  o.common_fraction.reset();
  EXPECT_TRUE(o.is_valid(2, &error)) << error;
  EXPECT_EQ(*o.resolved().common_fraction, 0.8);  // the registry's default fills what is not given
  EXPECT_FALSE(o.resolved().density.has_value());
}

TEST(Operators, LambdaListsAndRanges) {
  EXPECT_EQ(parse_lambda_list("0.1,0.5,0.8", "--lambda"), (std::vector<double>{0.1, 0.5, 0.8}));
  const auto range = parse_lambda_list("0.1:1.0:0.1", "--lambda");
  ASSERT_EQ(range.size(), 10u);
  EXPECT_EQ(range[2], 0.3);
  EXPECT_EQ(range.back(), 1.0);
  EXPECT_EQ(lambda_folder_name(0.3), "lambda-0.3");
  EXPECT_EQ(lambda_folder_name(1.0), "lambda-1");
  for (const char* bad : {"", "abc", "0.1,,0.2", "1:0:0.1", "0:1:0", "0:1", "0.5,0.5", "nan"}) EXPECT_THROW(parse_lambda_list(bad, "--lambda"), Error) << bad;
}

}  // namespace
}  // namespace pwmerge::test
