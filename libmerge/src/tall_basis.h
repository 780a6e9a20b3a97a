// The two routes to the orthonormal basis of a tall stack's column space that
// orthonormal_column_basis() (core_space.h) chooses between. Both end the same way: stack = Q R
// with Q thin and orthonormal, SVD(R) = W S Z^T, basis Q W (the left singular vectors of the
// stack, before the sign convention). They differ in how Q and R are found.
//
//  * householder_basis: Householder QR (Eigen's blocked, partly level-2 panels), the thin Q
//    formed explicitly. Backward stable for every stack, rank-deficient ones included.
//  * cholesky_qr2_basis: Cholesky QR twice (Fukaya, Nakatsukasa, Yamamoto et al.): G = X^T X,
//    G = U^T U, X <- X U^-1, done on the stack and once more on the result, R = U2 U1. Every
//    step is a level-3 BLAS call (syrk, trsm) at the machine's GEMM rate. It is orthonormal to
//    rounding only while the stack is well conditioned, so it answers nullopt when a Cholesky
//    factorisation breaks down or the condition number read off SVD(R) exceeds
//    kCholeskyQr2MaxCondition, and the caller falls back to Householder.
#pragma once

#include <Eigen/Dense>

#include <optional>

namespace pwmerge::detail {

// Well inside the region where CholeskyQR2's orthogonality error stays O(m R u): measured here
// at 2e-14 (the Householder route's own) for stacks of condition 1e6, 1536..6144 x 144..1152.
inline constexpr double kCholeskyQr2MaxCondition = 1e6;

// x = Q R by Householder, Q thin (rows x cols, orthonormal columns), R upper triangular; rows >= cols.
struct ThinQr {
  Eigen::MatrixXd q, r;
};
ThinQr householder_thin_qr(const Eigen::MatrixXd& x);

Eigen::MatrixXd householder_basis(const Eigen::MatrixXd& stack);  // rows > cols
std::optional<Eigen::MatrixXd> cholesky_qr2_basis(const Eigen::MatrixXd& stack);  // rows > cols

}  // namespace pwmerge::detail
