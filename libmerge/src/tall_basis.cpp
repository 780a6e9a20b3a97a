#include "tall_basis.h"

#include <pwmerge/error.h>

namespace pwmerge::detail {

ThinQr householder_thin_qr(const Eigen::MatrixXd& x) {
  PWM_ASSERT(x.rows() >= x.cols());
  const Eigen::HouseholderQR<Eigen::MatrixXd> qr(x);
  const Eigen::Index k = x.cols();
  // The thin Q formed once (blocked Householder), not the full m x m one.
  return {qr.householderQ() * Eigen::MatrixXd::Identity(x.rows(), k), qr.matrixQR().topRows(k).triangularView<Eigen::Upper>()};
}

Eigen::MatrixXd householder_basis(const Eigen::MatrixXd& stack) {
  PWM_ASSERT(stack.rows() > stack.cols());
  const ThinQr qr = householder_thin_qr(stack);
  Eigen::BDCSVD<Eigen::MatrixXd> svd(qr.r, Eigen::ComputeFullU);
  return qr.q * svd.matrixU();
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

}  // namespace

std::optional<Eigen::MatrixXd> cholesky_qr2_basis(const Eigen::MatrixXd& stack) {
  PWM_ASSERT(stack.rows() > stack.cols());
  Eigen::MatrixXd q = stack, u1, u2;
  if (!cholesky_qr_step(q, u1) || !cholesky_qr_step(q, u2)) return std::nullopt;
  const Eigen::MatrixXd rfac = u2.triangularView<Eigen::Upper>() * u1.triangularView<Eigen::Upper>().toDenseMatrix();
  Eigen::BDCSVD<Eigen::MatrixXd> svd(rfac, Eigen::ComputeFullU);
  const Eigen::VectorXd& s = svd.singularValues();
  if (!(s(s.size() - 1) * kCholeskyQr2MaxCondition >= s(0))) return std::nullopt;
  return q * svd.matrixU();
}

}  // namespace pwmerge::detail
