#include <pwmerge/model_stock.h>

#include <pwmerge/error.h>

#include "core_matrices.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace pwmerge {
namespace {

// The experts' Frobenius norms and their pairwise inner products (inner(i, j), i < j).
struct Products {
  std::vector<double> norms;
  Eigen::MatrixXd inner;
};

// Entry by entry, as the definition reads.
Products products_of(const std::vector<Eigen::MatrixXd>& tensors) {
  const std::size_t k = tensors.size();
  Products p{std::vector<double>(k), Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k))};
  for (std::size_t i = 0; i < k; ++i) {
    PWM_ASSERT(tensors[i].rows() == tensors[0].rows() && tensors[i].cols() == tensors[0].cols());
    p.norms[i] = tensors[i].norm();
  }
  for (std::size_t i = 0; i < k; ++i)
    for (std::size_t j = i + 1; j < k; ++j)
      p.inner(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = (tensors[i].array() * tensors[j].array()).sum();
  return p;
}

// From the cores' factors M_t = P_t Q_t, without forming a core: <M_i, M_j> = tr(Q_i^T P_i^T
// P_j Q_j) is the sum of the entries of (P_i^T P_j) o (Q_i Q_j^T), the (i, j) blocks of the
// Grams G_P = P^T P and G_Q = Q Q^T of the stacked factors. Two R x R Grams (4 R^3 flops)
// instead of K^2 / 2 pairwise passes over R x R cores (about K^4 r^2 entries read; a 144-expert
// bank had not finished in 13 minutes that way, against 179 s now). The same quantities to
// rounding, not bit for bit.
Products products_of(const std::vector<LowRankUpdate>& factors) {
  const std::size_t k = factors.size();
  std::vector<Eigen::Index> at(k + 1, 0);
  for (std::size_t t = 0; t < k; ++t) at[t + 1] = at[t] + factors[t].rank();
  const Eigen::Index rank = at[k], rows = factors.front().b.rows(), cols = factors.front().a.cols();
  Eigen::MatrixXd p(rows, rank), q(rank, cols);
  for (std::size_t t = 0; t < k; ++t) {
    PWM_ASSERT(factors[t].b.rows() == rows && factors[t].a.cols() == cols);
    p.middleCols(at[t], factors[t].rank()) = factors[t].b;
    q.middleRows(at[t], factors[t].rank()) = factors[t].a;
  }
  const Eigen::MatrixXd gp = p.transpose() * p, gq = q * q.transpose();
  const auto block_product = [&](std::size_t i, std::size_t j) {
    const Eigen::Index ri = at[i + 1] - at[i], rj = at[j + 1] - at[j];
    return (gp.block(at[i], at[j], ri, rj).array() * gq.block(at[i], at[j], ri, rj).array()).sum();
  };
  Products out{std::vector<double>(k), Eigen::MatrixXd::Zero(static_cast<Eigen::Index>(k), static_cast<Eigen::Index>(k))};
  for (std::size_t i = 0; i < k; ++i) {
    // A sum of products of two positive semidefinite blocks' entries: >= 0 but for rounding.
    out.norms[i] = std::sqrt(std::max(0.0, block_product(i, i)));
    for (std::size_t j = i + 1; j < k; ++j) out.inner(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) = block_product(i, j);
  }
  return out;
}

// t from the products (refusing what is undefined), times the mean of the matrices.
template <typename Matrices>
Eigen::MatrixXd model_stock_of(const Products& p, Matrices& matrices, std::string_view module, Json* diagnostics) {
  const std::string name(module);
  const std::size_t count = p.norms.size();
  PWM_ASSERT(matrices.size() == count);
  for (std::size_t i = 0; i < count; ++i)
    if (p.norms[i] == 0)
      throw_tensor_error(ErrorCategory::kUnsupported, "", name,
                         "model-stock: expert " + std::to_string(i) + " of this module has a zero update, so its angle is undefined");
  double cosine_sum = 0;
  for (std::size_t i = 0; i < count; ++i)
    for (std::size_t j = i + 1; j < count; ++j)
      cosine_sum += p.inner(static_cast<Eigen::Index>(i), static_cast<Eigen::Index>(j)) / (p.norms[i] * p.norms[j]);
  const double pairs = static_cast<double>(count * (count - 1) / 2);
  const double c = std::clamp(cosine_sum / pairs, -1.0, 1.0);
  const double k = static_cast<double>(count);
  const double denominator = 1 + (k - 1) * c;
  if (!(denominator > 1e-12))
    throw_tensor_error(ErrorCategory::kUnsupported, "", name,
                       "model-stock: the experts' unit updates sum to zero (mean cosine " + std::to_string(c) + "), so t is undefined");
  const double t = k * c / denominator;
  Eigen::MatrixXd mean = Eigen::MatrixXd::Zero(matrices.rows(), matrices.cols());
  for (std::size_t i = 0; i < matrices.size(); ++i) mean += matrices.whole(i);
  mean /= k;
  if (diagnostics) *diagnostics = {{"mean_cosine", c}, {"t", t}};
  return t * mean;
}

void require_two(std::size_t count, std::string_view module) {
  if (count < 2)
    throw_tensor_error(ErrorCategory::kUnsupported, "", std::string(module),
                       "model-stock needs at least two experts adapting a module; " + std::to_string(count) + " adapt this one");
}

}  // namespace

Eigen::MatrixXd model_stock_merge(const std::vector<Eigen::MatrixXd>& tensors, std::string_view module, Json* diagnostics) {
  require_two(tensors.size(), module);
  detail::HeldMatrices held(tensors);
  return model_stock_of(products_of(tensors), held, module, diagnostics);
}

Eigen::MatrixXd model_stock_operator(const OperatorInput& in, const MergeOptions&, Json* diagnostics) {
  if (!in.factors) return model_stock_merge(in.tensors, in.module, diagnostics);
  require_two(in.factors->size(), in.module);
  const Products products = products_of(*in.factors);
  return visit_matrices(in, [&](auto& matrices) { return model_stock_of(products, matrices, in.module, diagnostics); });
}

}  // namespace pwmerge
