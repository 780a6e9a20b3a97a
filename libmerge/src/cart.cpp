#include <pwmerge/cart.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

#include <cmath>

namespace pwmerge {

Eigen::Index cart_rank(double rank_fraction, Eigen::Index rows, Eigen::Index cols) {
  return static_cast<Eigen::Index>(std::ceil(rank_fraction * static_cast<double>(std::min(rows, cols))));
}

Eigen::MatrixXd cart_merge(const std::vector<Eigen::MatrixXd>& tensors, double rank_fraction, double beta, Json* diagnostics) {
  PWM_ASSERT(!tensors.empty() && rank_fraction > 0 && rank_fraction <= 1);
  const Eigen::Index rows = tensors.front().rows(), cols = tensors.front().cols();
  Eigen::MatrixXd avg = Eigen::MatrixXd::Zero(rows, cols);
  for (const auto& t : tensors) {
    PWM_ASSERT(t.rows() == rows && t.cols() == cols);
    avg += t;
  }
  avg /= static_cast<double>(tensors.size());
  const Eigen::Index k = cart_rank(rank_fraction, rows, cols);
  Eigen::MatrixXd low_rank = Eigen::MatrixXd::Zero(rows, cols);
  std::vector<double> captured;  // each deviation's energy share in its top k triplets
  for (const auto& t : tensors) {
    const Eigen::MatrixXd deviation = t - avg;
    if (k >= std::min(rows, cols)) {
      low_rank += deviation;  // SVD_k is the deviation itself
      captured.push_back(1.0);
      continue;
    }
    const ThinSvd svd = thin_svd(deviation);
    low_rank += svd.u.leftCols(k) * svd.s.head(k).asDiagonal() * svd.v.leftCols(k).transpose();
    const double total = svd.s.squaredNorm();
    captured.push_back(total > 0 ? svd.s.head(k).squaredNorm() / total : 1.0);
  }
  if (diagnostics) *diagnostics = {{"rank", k}, {"energy_fraction_per_expert", captured}};
  return avg + beta * low_rank;
}

Eigen::MatrixXd cart_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return cart_merge(in.tensors, *o.rank_fraction, *o.beta, diagnostics);
}

}  // namespace pwmerge
