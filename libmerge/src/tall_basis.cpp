#include "tall_basis.h"

#include "gemm.h"
#include "lapack_svd.h"

#include <pwmerge/error.h>

namespace pwmerge::detail {

ThinQr householder_thin_qr(const Eigen::MatrixXd& x) {
  PWM_ASSERT(x.rows() >= x.cols());
  use_single_threaded_blas();
  const Eigen::HouseholderQR<Eigen::MatrixXd> qr(x);
  const Eigen::Index k = x.cols();
  // The thin Q formed once (blocked Householder), not the full m x m one.
  return {qr.householderQ() * Eigen::MatrixXd::Identity(x.rows(), k), qr.matrixQR().topRows(k).triangularView<Eigen::Upper>()};
}

namespace {

// x <- x U^-1 with G = x^T x = U^T U; false when G is not numerically positive definite.
bool cholesky_qr_step(Eigen::MatrixXd& x, Eigen::MatrixXd& u) {
  Eigen::MatrixXd gram = Eigen::MatrixXd::Zero(x.cols(), x.cols());
  gram.selfadjointView<Eigen::Upper>().rankUpdate(x.transpose());
  const Eigen::LLT<Eigen::MatrixXd, Eigen::Upper> llt(gram);
  if (llt.info() != Eigen::Success) return false;
  u = llt.matrixU();
  if (!(u.diagonal().minCoeff() > 0)) return false;
  u.triangularView<Eigen::Upper>().solveInPlace<Eigen::OnTheRight>(x);
  return true;
}

std::optional<ThinQr> cholesky_qr2(const Eigen::MatrixXd& stack) {
  ThinQr qr{stack, {}};
  Eigen::MatrixXd u1, u2;
  if (!cholesky_qr_step(qr.q, u1) || !cholesky_qr_step(qr.q, u2)) return std::nullopt;
  qr.r = u2.triangularView<Eigen::Upper>() * u1.triangularView<Eigen::Upper>().toDenseMatrix();
  return qr;
}

}  // namespace

std::optional<StackBasis> stack_basis_by(const Eigen::MatrixXd& stack, QrRoute route) {
  PWM_ASSERT(stack.rows() > stack.cols());
  // Before the first product: OpenBLAS's own threads would change the bits with their count.
  use_single_threaded_blas();
  std::optional<ThinQr> qr = route == QrRoute::kCholeskyQr2 ? cholesky_qr2(stack) : householder_thin_qr(stack);
  if (!qr) return std::nullopt;
  const ThinSvd svd = lapack_thin_svd(qr->r, "Core Space basis");  // R is square: thin U is all of U
  const Eigen::VectorXd& s = svd.s;
  if (route == QrRoute::kCholeskyQr2 && !(s(s.size() - 1) * kCholeskyQr2MaxCondition >= s(0))) return std::nullopt;
  const Eigen::MatrixXd& w = svd.u;
  return StackBasis{qr->q * w, w.transpose() * qr->r, route};
}

StackBasis stack_basis(const Eigen::MatrixXd& stack) {
  if (std::optional<StackBasis> fast = stack_basis_by(stack, QrRoute::kCholeskyQr2)) return std::move(*fast);
  return *stack_basis_by(stack, QrRoute::kHouseholder);
}

}  // namespace pwmerge::detail
