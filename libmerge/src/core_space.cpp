#include <pwmerge/core_space.h>

#include <pwmerge/error.h>
#include <pwmerge/nonlinear_operators.h>

#include "lapack_svd.h"
#include "tall_basis.h"

#include <optional>

namespace pwmerge {

void apply_sign_convention(Eigen::MatrixXd& basis, Eigen::MatrixXd* coordinates) {
  PWM_ASSERT(!coordinates || coordinates->rows() == basis.cols());
  for (Eigen::Index j = 0; j < basis.cols(); ++j) {
    Eigen::Index best = 0;
    double best_abs = -1.0;
    for (Eigen::Index i = 0; i < basis.rows(); ++i) {
      const double v = std::abs(basis(i, j));
      if (v > best_abs) {  // strict: the lowest index wins ties
        best_abs = v;
        best = i;
      }
    }
    if (basis(best, j) < 0) {
      basis.col(j) = -basis.col(j);
      if (coordinates) coordinates->row(j) = -coordinates->row(j);
    }
  }
}

namespace {

// The oriented basis of a stack's column space and the stack's coordinates in it,
// basis^T stack, each row flipped with its basis vector.
detail::StackBasis oriented_basis(const Eigen::MatrixXd& stack) {
  detail::StackBasis out;
  if (stack.rows() > stack.cols()) {
    // stack = Q R, SVD(R) = W S Z^T  =>  the left singular vectors of the stack are Q W; the
    // level-3 route when the stack is well conditioned, else Householder (tall_basis.h).
    out = detail::stack_basis(stack);
  } else {
    out.basis = detail::lapack_thin_svd(stack, "Core Space basis").u;  // m x m, p = min(m, R) = m
    out.coordinates = out.basis.transpose() * stack;
  }
  apply_sign_convention(out.basis, &out.coordinates);
  return out;
}

}  // namespace

Eigen::MatrixXd orthonormal_column_basis(const Eigen::MatrixXd& stack) { return oriented_basis(stack).basis; }

CoreSpace build_core_space(const std::vector<ExpertFactors>& experts, Cores cores) {
  PWM_ASSERT(!experts.empty());
  const Eigen::Index m = experts.front().b.rows(), n = experts.front().a.cols();
  Eigen::Index total = 0;
  for (const auto& e : experts) {
    PWM_ASSERT(e.b.rows() == m && e.a.cols() == n && e.b.cols() == e.a.rows());
    total += e.b.cols();
  }
  Eigen::MatrixXd b_stack(m, total), a_stack_t(n, total);
  for (Eigen::Index at = 0; const auto& e : experts) {
    b_stack.middleCols(at, e.b.cols()) = e.b;
    a_stack_t.middleCols(at, e.a.rows()) = e.a.transpose();
    at += e.b.cols();
  }
  // The row space of A is the column space of A^T; working on the transpose is what makes the
  // thin SVD of the wide stack cheap.
  detail::StackBasis b = oriented_basis(b_stack), a = oriented_basis(a_stack_t);
  CoreSpace space;
  space.u_b = std::move(b.basis);
  space.v_a = std::move(a.basis);
  // U_B^T B_t and A_t V_A = (V_A^T A_t^T)^T are the stacks' coordinates, block by block: no
  // m-sized product per expert.
  if (cores == Cores::kFormed) space.cores.reserve(experts.size());
  space.factors.reserve(experts.size());
  for (Eigen::Index at = 0; const auto& e : experts) {
    const Eigen::Index r = e.b.cols();
    LowRankUpdate f{b.coordinates.middleCols(at, r), a.coordinates.middleCols(at, r).transpose()};
    at += r;
    if (cores == Cores::kFormed) space.cores.push_back(f.b * f.a);
    space.factors.push_back(std::move(f));
  }
  return space;
}
Eigen::MatrixXd CoreSpace::reconstruct_dense(const Eigen::MatrixXd& merged_core) const {
  return u_b * merged_core * v_a.transpose();
}

LowRankUpdate CoreSpace::reconstruct_factors(const Eigen::MatrixXd& merged_core) const {
  return {u_b * merged_core, v_a.transpose()};
}

LowRankUpdate truncate_update(const LowRankUpdate& update, Eigen::Index rank, TruncationReport* report) {
  PWM_ASSERT(rank >= 1);
  // B = Qb Rb, A^T = Qa Ra  =>  B A = Qb (Rb Ra^T) Qa^T; the SVD of the small core gives the rest.
  // Qb^T B and Qa^T A^T are the coordinates the bases come with: no product with B or A again.
  const detail::StackBasis b = oriented_basis(update.b), a = oriented_basis(update.a.transpose());
  const Eigen::MatrixXd& qb = b.basis;
  const Eigen::MatrixXd& qa = a.basis;
  const Eigen::MatrixXd core = b.coordinates * a.coordinates.transpose();
  const ThinSvd svd = thin_svd(core);
  const Eigen::VectorXd& s = svd.s;
  const Eigen::Index keep = std::min<Eigen::Index>(rank, s.size());
  const Eigen::MatrixXd u = svd.u.leftCols(keep), v = svd.v.leftCols(keep);
  if (report) {
    const double total = s.squaredNorm();
    report->kept = keep;
    report->dropped_energy_fraction = total > 0 ? s.tail(s.size() - keep).squaredNorm() / total : 0.0;
  }
  return {qb * u * s.head(keep).asDiagonal(), v.transpose() * qa.transpose()};
}

}  // namespace pwmerge

namespace pwmerge {

LowRankUpdate truncate_dense(const Eigen::MatrixXd& update, Eigen::Index rank, TruncationReport* report) {
  PWM_ASSERT(rank >= 1);
  const ThinSvd svd = thin_svd(update);
  const Eigen::Index keep = std::min<Eigen::Index>(rank, svd.s.size());
  if (report) {
    const double total = svd.s.squaredNorm();
    report->kept = keep;
    report->dropped_energy_fraction = total > 0 ? svd.s.tail(svd.s.size() - keep).squaredNorm() / total : 0.0;
  }
  return {svd.u.leftCols(keep) * svd.s.head(keep).asDiagonal(), svd.v.leftCols(keep).transpose()};
}

}  // namespace pwmerge
