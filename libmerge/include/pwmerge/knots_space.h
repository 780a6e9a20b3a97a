// pwmerge/knots_space.h — the KnOTS alignment space of one module (`--space knots`).
//
// KnOTS (Stoica et al., "Model merging with SVD to tie the KnOTS", ICLR 2025; gstoica27/KnOTS
// task_merger.py) aligns the experts' updates with one SVD of their column concatenation
//   C = [dW_1 ... dW_K] = U diag(s) [V_1 ... V_K]      (m x K n)
// keeps the components with s > 1e-5 (absolute, strict, as the official code), and merges the
// per-expert objects s V_t = U^T dW_t (k x n, in the input coordinates) with an elementwise
// operator; the merged update is dW = U Y. pwmerge builds the same basis from the Core Space
// without forming C: with dW_t = U_B M_t V_A^T, C = U_B [M_1 ... M_K] blkdiag(V_A^T), and
// blkdiag(V_A^T) has orthonormal rows, so the SVD of C is U_B times the SVD of the p x K q
// matrix G = [M_1 ... M_K] = U_c S W^T: U = U_B U_c and s V_t = U_c^T M_t V_A^T. Unlike Core
// Space, KnOTS aligns the output side only; its objects stay n wide. Departures from the
// official code: the space is per module (the official TIES trims over the whole model at
// once), the objects are kept in double (the official code casts to fp32), and Core Space's sign
// convention fixes each column of U (any consistent flip leaves elementwise merges unchanged).
// The core-space authors' variant (merging the raw V_t) is not offered.
//
// Contract: deterministic; U has orthonormal columns, k <= min(m, sum r_t); objects one per expert.
#pragma once

#include <pwmerge/core_space.h>
#include <pwmerge/low_rank.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge {

inline constexpr double kKnotsCut = 1e-5;  // singular values <= this are dropped

struct KnotsSpace {
  Eigen::MatrixXd u;                     // m x k, orthonormal columns
  Eigen::VectorXd s;                     // the k kept singular values of C, descending
  std::vector<Eigen::MatrixXd> objects;  // one k x n matrix s V_t = U^T dW_t per expert, in input order

  // dW = U Y as factors of inner dimension `rank` >= k: [U 0] (m x rank) and [Y; 0] (rank x n).
  LowRankUpdate reconstruct_factors(const Eigen::MatrixXd& merged, Eigen::Index rank) const;
};

KnotsSpace build_knots_space(const CoreSpace& core);

}  // namespace pwmerge
