// cart: the reference's hand-worked case (operators-more.md section 5, after the Core Space
// authors' get_cart_delta_w), the rank rule (math.ceil of the double product), the two-expert
// and full-rank cases that reduce to the average, and Core Space = weight space on a bank when
// both use the same k.
#include "merge/bank_fixture.h"

#include <pwmerge/cart.h>
#include <pwmerge/core_space.h>
#include <pwmerge/static_merge.h>

#include <gtest/gtest.h>

namespace pwmerge::test {
namespace {

Eigen::MatrixXd diag(double a, double b) { return mat({{a, 0}, {0, b}}); }

TEST(Cart, AverageplusBetaTimesTheRankReducedDeviations) {
  Json diagnostics;
  const Eigen::MatrixXd merged = cart_merge({diag(6, 0), diag(0, 4), diag(1, 0.5)}, 0.04, 0.1, &diagnostics);
  EXPECT_LT((merged - diag(77.0 / 30, 1.75)).cwiseAbs().maxCoeff(), 1e-14);
  EXPECT_EQ(diagnostics["rank"], 1);
}

TEST(Cart, RankIsTheCeilingOfTheDoubleProduct) {
  EXPECT_EQ(cart_rank(0.04, 128, 128), 6);
  EXPECT_EQ(cart_rank(0.04, 768, 1024), 31);
  EXPECT_EQ(cart_rank(0.07, 100, 100), 8);  // 0.07 * 100 = 7.000000000000001 in double
}

TEST(Cart, ReducesToTheAverage) {
  const Eigen::MatrixXd a = random_matrix(5, 4, 1), b = random_matrix(5, 4, 2), c = random_matrix(5, 4, 3);
  // Two experts: the deviations are negatives of each other and cancel.
  EXPECT_LT((cart_merge({a, b}, 0.04, 0.1) - (a + b) / 2).cwiseAbs().maxCoeff(), 1e-14);
  // k >= min(rows, cols): the deviations sum to zero.
  EXPECT_LT((cart_merge({a, b, c}, 1.0, 0.7) - (a + b + c) / 3).cwiseAbs().maxCoeff(), 1e-14);
}

TEST(Cart, CoreSpaceEqualsWeightSpaceForTheSameRank) {
  TempDir dir;
  const ExpertBank bank = one_module_bank(dir.path(), 3, 10);
  const BankModule& m = bank.modules().front();
  // R = 9 and min(m, n) = 12: rank fraction 0.05 gives k = 1 in both spaces.
  MergeOptions o;
  o.method = MergeMethod::kCart;
  o.rank_fraction = 0.05;
  ASSERT_EQ(cart_rank(0.05, 9, 9), cart_rank(0.05, 12, 14));
  const ModuleUpdate core = make_static_merge(bank, o)->update(m);
  o.space = MergeSpace::kWeight;
  const ModuleUpdate weight = make_static_merge(bank, o)->update(m);
  ASSERT_TRUE(weight.is_dense());
  const Eigen::MatrixXd from_core = core.low_rank.b * core.low_rank.a;
  EXPECT_LT((from_core - weight.dense).norm(), 1e-12 * weight.dense.norm());
  EXPECT_EQ(core.diagnostics["rank"], 1);
}

}  // namespace
}  // namespace pwmerge::test
