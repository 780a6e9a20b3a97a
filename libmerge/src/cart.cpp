#include <pwmerge/cart.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

#include "core_matrices.h"

#include <cmath>

namespace pwmerge {
namespace {

// Two passes over the matrices, the average and then each deviation, so that formed cores are
// formed twice and never held together (a 144-expert Core Space's cores are 1.5 GB a module).
template <typename Matrices>
Eigen::MatrixXd cart_of(Matrices& matrices, double rank_fraction, double beta, Json* diagnostics) {
  PWM_ASSERT(matrices.size() > 0 && rank_fraction > 0 && rank_fraction <= 1);
  const Eigen::Index rows = matrices.rows(), cols = matrices.cols();
  Eigen::MatrixXd avg = Eigen::MatrixXd::Zero(rows, cols);
  for (std::size_t t = 0; t < matrices.size(); ++t) avg += matrices.whole(t);
  avg /= static_cast<double>(matrices.size());
  const Eigen::Index k = cart_rank(rank_fraction, rows, cols);
  Eigen::MatrixXd low_rank = Eigen::MatrixXd::Zero(rows, cols);
  std::vector<double> captured;  // each deviation's energy share in its top k triplets
  Eigen::MatrixXd deviation;
  for (std::size_t t = 0; t < matrices.size(); ++t) {
    deviation = matrices.whole(t) - avg;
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

}  // namespace

Eigen::Index cart_rank(double rank_fraction, Eigen::Index rows, Eigen::Index cols) {
  return static_cast<Eigen::Index>(std::ceil(rank_fraction * static_cast<double>(std::min(rows, cols))));
}

Eigen::MatrixXd cart_merge(const std::vector<Eigen::MatrixXd>& tensors, double rank_fraction, double beta, Json* diagnostics) {
  PWM_ASSERT(!tensors.empty());
  detail::HeldMatrices held(tensors);
  return cart_of(held, rank_fraction, beta, diagnostics);
}

Eigen::MatrixXd cart_operator(const OperatorInput& in, const MergeOptions& o, Json* diagnostics) {
  return visit_matrices(in, [&](auto& matrices) { return cart_of(matrices, *o.rank_fraction, *o.beta, diagnostics); });
}

}  // namespace pwmerge
