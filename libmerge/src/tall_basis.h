// The orthonormal basis of a tall stack's column space that Core Space is built on, and the
// stack's coordinates in it. Both routes end the same way: stack = Q R with Q thin and
// orthonormal, SVD(R) = W S Z^T, basis Q W (the stack's left singular vectors, before the sign
// convention), coordinates W^T R (= basis^T stack, with no m-sized product). They differ in how
// Q and R are found.
//
//  * kHouseholder: Householder QR (Eigen's blocked, partly level-2 panels), the thin Q formed
//    explicitly. Backward stable for every stack, rank-deficient ones included.
//  * kCholeskyQr2: Cholesky QR twice (Fukaya, Nakatsukasa, Yamamoto et al.): G = X^T X,
//    G = U^T U, X <- X U^-1, done on the stack and once more on the result, R = U2 U1. Every
//    step is a level-3 BLAS call (syrk, trsm) at the machine's GEMM rate. It is orthonormal to
//    rounding only while the stack is well conditioned, so it is refused when a Cholesky
//    factorisation breaks down or the condition number read off SVD(R) exceeds
//    kCholeskyQr2MaxCondition.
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

enum class QrRoute { kCholeskyQr2, kHouseholder };

struct StackBasis {
  Eigen::MatrixXd basis;        // m x R, orthonormal columns
  Eigen::MatrixXd coordinates;  // R x R, basis^T stack
  QrRoute route = QrRoute::kHouseholder;  // how Q R was found (the wide case's SVD: neither, left at this)
};

// By the given route (rows > cols); nullopt when Cholesky QR2 is refused.
std::optional<StackBasis> stack_basis_by(const Eigen::MatrixXd& stack, QrRoute route);
// Cholesky QR2 where it serves, else Householder.
StackBasis stack_basis(const Eigen::MatrixXd& stack);

}  // namespace pwmerge::detail
