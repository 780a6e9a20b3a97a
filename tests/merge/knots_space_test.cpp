// The KnOTS space (knots_space.h): the reference's hand-worked cases (operators-more.md
// section 6, after the official KnOTS SVDMerger: U diag(s) V_t reproduces each update, the
// 1e-5 cut drops a negligible expert), the factor route against a dense SVD of the concatenated
// updates with an elementwise operator applied to U^T dW_t, and through the bank: density 1
// is task arithmetic and the planned rank is the factors' inner dimension.
#include "merge/bank_fixture.h"

#include <pwmerge/core_space.h>
#include <pwmerge/knots_space.h>
#include <pwmerge/nonlinear_operators.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
namespace {

ExpertFactors factors(Eigen::MatrixXd b, Eigen::MatrixXd a) { return {std::move(b), std::move(a)}; }

TEST(KnotsSpace, ReproducesEachUpdateAndCutsNegligibleComponents) {
  const std::vector<ExpertFactors> experts = {factors(mat({{1}, {0}}), mat({{1, 0}})), factors(mat({{0}, {2}}), mat({{0, 1}}))};
  const KnotsSpace knots = build_knots_space(build_core_space(experts));
  ASSERT_EQ(knots.s.size(), 2);
  EXPECT_NEAR(knots.s(0), 2, 1e-15);
  EXPECT_NEAR(knots.s(1), 1, 1e-15);
  for (std::size_t t = 0; t < 2; ++t)
    EXPECT_LT((knots.u * knots.objects[t] - experts[t].b * experts[t].a).cwiseAbs().maxCoeff(), 1e-15) << t;
  // dW_2 scaled by 1e-7: its singular value is below the cut, so only dW_1 remains.
  const std::vector<ExpertFactors> tiny = {experts[0], factors(1e-7 * experts[1].b, experts[1].a)};
  const KnotsSpace cut = build_knots_space(build_core_space(tiny));
  ASSERT_EQ(cut.u.cols(), 1);
  EXPECT_LT((cut.u * (cut.objects[0] + cut.objects[1]) - mat({{1, 0}, {0, 0}})).cwiseAbs().maxCoeff(), 1e-15);
}

TEST(KnotsSpace, FactorRouteEqualsTheDenseSvdOfTheConcatenatedUpdates) {
  std::vector<ExpertFactors> experts;
  for (int t = 0; t < 3; ++t) experts.push_back(factors(random_matrix(12, 3, 50 + t), random_matrix(3, 10, 60 + t)));
  const KnotsSpace knots = build_knots_space(build_core_space(experts));
  Eigen::MatrixXd c(12, 30);
  for (int t = 0; t < 3; ++t) c.middleCols(10 * t, 10) = experts[static_cast<std::size_t>(t)].b * experts[static_cast<std::size_t>(t)].a;
  Eigen::JacobiSVD<Eigen::MatrixXd> dense(c, Eigen::ComputeThinU);
  ASSERT_EQ(knots.u.cols(), 9);  // rank C = sum r_t here
  EXPECT_LT((knots.u.transpose() * knots.u - Eigen::MatrixXd::Identity(9, 9)).cwiseAbs().maxCoeff(), 1e-13);
  EXPECT_LT((knots.s - dense.singularValues().head(9)).cwiseAbs().maxCoeff(), 1e-12);
  // TIES on U^T dW_t with the dense U: any consistent sign of U's columns gives the same U Y.
  const Eigen::MatrixXd u = dense.matrixU().leftCols(9);
  std::vector<Eigen::MatrixXd> dense_objects;
  for (int t = 0; t < 3; ++t) dense_objects.push_back(u.transpose() * c.middleCols(10 * t, 10));
  const Eigen::MatrixXd expected = u * ties_merge(dense_objects, 0.3, SignMethod::kMass, nullptr);
  const Eigen::MatrixXd got = knots.u * ties_merge(knots.objects, 0.3, SignMethod::kMass, nullptr);
  EXPECT_LT((got - expected).norm(), 1e-12 * expected.norm());
}

TEST(KnotsSpace, ThroughTheBankDensityOneIsTaskArithmetic) {
  TempDir dir;
  const ExpertBank bank = one_module_bank(dir.path(), 3, 10);
  const BankModule& m = bank.modules().front();
  MergeOptions ta;
  ta.method = MergeMethod::kTA;
  ta.weights = {1.0, -0.5, 2.0};
  MergeOptions mp = ta;
  mp.method = MergeMethod::kMagnitudePrune;
  mp.density = 1.0;
  mp.space = MergeSpace::kKnots;
  const auto merge = make_static_merge(bank, mp);
  const ModuleUpdate u = merge->update(m);
  EXPECT_EQ(static_cast<std::uint64_t>(u.low_rank.rank()), merge->rank(m));
  EXPECT_EQ(u.diagnostics["knots_rank"], 9);
  const Eigen::MatrixXd expected = weight_space_update(bank, m, ta);
  EXPECT_LT((u.low_rank.b * u.low_rank.a - expected).norm(), 1e-12 * expected.norm());
  // Spectral and Frobenius methods do not run there.
  MergeOptions tsv;
  tsv.method = MergeMethod::kTSV;
  tsv.space = MergeSpace::kKnots;
  std::string error;
  EXPECT_FALSE(tsv.is_valid(3, &error));
  EXPECT_EQ(error, "space knots given with method tsv: tsv runs in core, weight");
}

}  // namespace
}  // namespace pwmerge::test
