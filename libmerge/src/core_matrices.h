// The K matrices an operator merges (Core Space cores, KnOTS objects, dense updates), either
// held in memory or formed from their factors b_t a_t when the operator asks for one. Operators
// written against this interface (the registry's cores_from_factors methods) give the same bits
// either way and, on factors, hold a matrix or two instead of K (a 144-expert Core Space holds
// 1.5 GB of cores).
//
//   size(), rows(), cols()       K and the matrices' shape
//   whole(t)                     matrix t, valid until the next call
//   factors(t)                   matrix t's factors, or null when held without them
//
// A matrix is only ever formed whole, by the same product build_core_space forms a core with,
// so it has the held core's bits. (A product of a few of its columns does not always: the
// GEMM's rounding depends on where a column falls in its tiling.) The operators' tests compare
// the two routes bit for bit.
#pragma once

#include <pwmerge/error.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge::detail {

class HeldMatrices {
 public:
  // `factors`, when given, are the matrices' factors (matrices[t] = factors[t].b * factors[t].a).
  explicit HeldMatrices(const std::vector<Eigen::MatrixXd>& matrices, const std::vector<LowRankUpdate>* factors = nullptr)
      : m_(matrices), factors_(factors) {
    PWM_ASSERT(!matrices.empty() && (!factors || factors->size() == matrices.size()));
    for (const auto& x : matrices) PWM_ASSERT(x.rows() == rows() && x.cols() == cols());
  }
  std::size_t size() const { return m_.size(); }
  Eigen::Index rows() const { return m_.front().rows(); }
  Eigen::Index cols() const { return m_.front().cols(); }
  const Eigen::MatrixXd& whole(std::size_t t) { return m_[t]; }
  const LowRankUpdate* factors(std::size_t t) const { return factors_ ? &(*factors_)[t] : nullptr; }

 private:
  const std::vector<Eigen::MatrixXd>& m_;
  const std::vector<LowRankUpdate>* factors_;
};

class FormedMatrices {
 public:
  explicit FormedMatrices(const std::vector<LowRankUpdate>& factors) : f_(factors) {
    PWM_ASSERT(!factors.empty());
    for (const auto& u : factors) PWM_ASSERT(u.b.rows() == rows() && u.a.cols() == cols() && u.b.cols() == u.a.rows());
  }
  std::size_t size() const { return f_.size(); }
  Eigen::Index rows() const { return f_.front().b.rows(); }
  Eigen::Index cols() const { return f_.front().a.cols(); }
  const Eigen::MatrixXd& whole(std::size_t t) {
    whole_.noalias() = f_[t].b * f_[t].a;
    return whole_;
  }
  const LowRankUpdate* factors(std::size_t t) const { return &f_[t]; }

 private:
  const std::vector<LowRankUpdate>& f_;
  Eigen::MatrixXd whole_;
};

}  // namespace pwmerge::detail

namespace pwmerge {

// `visit(matrices)` on the matrices of `in`: held (OperatorInput::tensors), or formed from
// OperatorInput::factors when tensors is empty (MethodInfo::cores_from_factors).
template <typename Visit>
auto visit_matrices(const OperatorInput& in, Visit&& visit) {
  if (in.tensors.empty()) {
    PWM_ASSERT(in.factors != nullptr);
    detail::FormedMatrices formed(*in.factors);
    return visit(formed);
  }
  detail::HeldMatrices held(in.tensors, in.factors);
  return visit(held);
}

}  // namespace pwmerge
