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

Eigen::MatrixXd householder_basis(const Eigen::MatrixXd& s) { return detail::stack_basis_by(s, detail::QrRoute::kHouseholder)->basis; }

TEST(TallBasis, CholeskyQr2EqualsHouseholderOnWellConditionedStacks) {
  for (const double decades : {0.0, 3.0, 5.5}) {
    const Eigen::MatrixXd s = graded_stack(decades, 7);
    const std::optional<detail::StackBasis> fast = detail::stack_basis_by(s, detail::QrRoute::kCholeskyQr2);
    ASSERT_TRUE(fast.has_value()) << "condition 1e" << decades;
    const Eigen::MatrixXd reference = oriented(householder_basis(s));
    EXPECT_LT((oriented(fast->basis) - reference).norm(), 1e-10) << decades;
    EXPECT_LT(orthogonality_error(fast->basis), 1e-13) << decades;
    // It spans the stack: nothing of it is left outside.
    EXPECT_LT((s - fast->basis * (fast->basis.transpose() * s)).norm(), 1e-13 * s.norm()) << decades;
    // The coordinates W^T R are the stack seen in the basis, basis^T stack, without that product.
    EXPECT_LT((fast->coordinates - fast->basis.transpose() * s).norm(), 1e-13 * s.norm()) << decades;
    // And orthonormal_column_basis is that route, and stack_basis chooses it.
    EXPECT_EQ(orthonormal_column_basis(s), oriented(fast->basis)) << decades;
    EXPECT_EQ(detail::stack_basis(s).route, detail::QrRoute::kCholeskyQr2) << decades;
  }
}

TEST(TallBasis, IllConditionedAndRankDeficientStacksFallBackToHouseholder) {
  // Condition about 1e9: past the limit, so Householder, bit for bit.
  const Eigen::MatrixXd graded = graded_stack(9.0, 8);
  EXPECT_FALSE(detail::stack_basis_by(graded, detail::QrRoute::kCholeskyQr2).has_value());
  EXPECT_EQ(detail::stack_basis(graded).route, detail::QrRoute::kHouseholder);
  EXPECT_EQ(orthonormal_column_basis(graded), oriented(householder_basis(graded)));
  const detail::StackBasis fallback = detail::stack_basis(graded);
  EXPECT_LT((fallback.coordinates - fallback.basis.transpose() * graded).norm(), 1e-13 * graded.norm());
  EXPECT_LT(orthogonality_error(orthonormal_column_basis(graded)), 1e-13);
  // Identical experts: the stack repeats its columns, so its Gram matrix is singular.
  Eigen::MatrixXd twice(300, 16);
  twice << random_matrix(300, 8, 9), random_matrix(300, 8, 9);
  EXPECT_FALSE(detail::stack_basis_by(twice, detail::QrRoute::kCholeskyQr2).has_value());
  const Eigen::MatrixXd basis = orthonormal_column_basis(twice);
  EXPECT_EQ(basis, oriented(householder_basis(twice)));
  EXPECT_EQ(basis.cols(), 16) << "p = min(m, R) columns, the span completed by Householder";
  EXPECT_LT(orthogonality_error(basis), 1e-13);
}

}  // namespace
}  // namespace pwmerge::test
