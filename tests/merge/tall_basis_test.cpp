// The two QR routes of the Core Space basis (tall_basis.h): Cholesky QR twice where the stack is
// well conditioned, Householder otherwise; the choice, and the agreement of the two.
#include "util/test_util.h"

#include "tall_basis.h"

#include <pwmerge/core_space.h>

#include <gtest/gtest.h>

#include <cmath>

namespace pwmerge::test {
namespace {

Eigen::MatrixXd oriented(Eigen::MatrixXd basis) {
  apply_sign_convention(basis);
  return basis;
}

// A 300 x 24 stack whose columns are scaled from 1 down to 10^-decades: condition about 10^decades.
Eigen::MatrixXd graded_stack(double decades, std::uint64_t seed) {
  Eigen::MatrixXd s = random_matrix(300, 24, seed);
  for (Eigen::Index j = 0; j < s.cols(); ++j) s.col(j) *= std::pow(10.0, -decades * static_cast<double>(j) / 23.0);
  return s;
}

double orthogonality_error(const Eigen::MatrixXd& q) {
  return (q.transpose() * q - Eigen::MatrixXd::Identity(q.cols(), q.cols())).norm();
}

TEST(TallBasis, CholeskyQr2EqualsHouseholderOnWellConditionedStacks) {
  for (const double decades : {0.0, 3.0, 5.5}) {
    const Eigen::MatrixXd s = graded_stack(decades, 7);
    const std::optional<Eigen::MatrixXd> fast = detail::cholesky_qr2_basis(s);
    ASSERT_TRUE(fast.has_value()) << "condition 1e" << decades;
    const Eigen::MatrixXd reference = oriented(detail::householder_basis(s));
    EXPECT_LT((oriented(*fast) - reference).norm(), 1e-10) << decades;
    EXPECT_LT(orthogonality_error(*fast), 1e-13) << decades;
    // It spans the stack: nothing of it is left outside.
    EXPECT_LT((s - *fast * (fast->transpose() * s)).norm(), 1e-13 * s.norm()) << decades;
    // And orthonormal_column_basis is that route.
    EXPECT_EQ(orthonormal_column_basis(s), oriented(*fast)) << decades;
  }
}

TEST(TallBasis, IllConditionedAndRankDeficientStacksFallBackToHouseholder) {
  // Condition about 1e9: past the limit, so Householder, bit for bit.
  const Eigen::MatrixXd graded = graded_stack(9.0, 8);
  EXPECT_FALSE(detail::cholesky_qr2_basis(graded).has_value());
  EXPECT_EQ(orthonormal_column_basis(graded), oriented(detail::householder_basis(graded)));
  EXPECT_LT(orthogonality_error(orthonormal_column_basis(graded)), 1e-13);
  // Identical experts: the stack repeats its columns, so its Gram matrix is singular.
  Eigen::MatrixXd twice(300, 16);
  twice << random_matrix(300, 8, 9), random_matrix(300, 8, 9);
  EXPECT_FALSE(detail::cholesky_qr2_basis(twice).has_value());
  const Eigen::MatrixXd basis = orthonormal_column_basis(twice);
  EXPECT_EQ(basis, oriented(detail::householder_basis(twice)));
  EXPECT_EQ(basis.cols(), 16) << "p = min(m, R) columns, the span completed by Householder";
  EXPECT_LT(orthogonality_error(basis), 1e-13);
}

}  // namespace
}  // namespace pwmerge::test
