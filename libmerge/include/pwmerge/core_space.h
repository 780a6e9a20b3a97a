// pwmerge/core_space.h — Core Space of one module (Panariello, Marczak et al., NeurIPS 2025).
//
// For experts t = 1..K with factors B_t (m x r_t, scale folded in) and A_t (r_t x n), stack
//   B = [B_1 ... B_K] (m x R),  A = [A_1; ...; A_K] (R x n),  R = sum r_t,
// and take orthonormal bases U_B (m x p) of span(B) and V_A (n x q) of rowspan(A) from thin
// SVDs, p = min(m, R), q = min(n, R). The core matrices
//   M_t = U_B^T B_t A_t V_A   (p x q)
// reproduce every expert exactly, B_t A_t = U_B M_t V_A^T, so a merge can operate on the small
// M_t and the result dW = U_B M V_A^T is exact for every linear merge.
//
// Contract
//  * All arithmetic is in double precision. The thin SVDs run as a thin QR of the tall stack
//    followed by an SVD of the small triangular factor (the SVD of B is Q times the SVD of R),
//    the cheap and accurate route for R < m, n. The QR is Cholesky QR twice (level-3 BLAS) when
//    the stack's condition number is at most 1e6, where it is orthonormal to rounding, and
//    Householder QR otherwise (rank-deficient stacks, such as identical experts, included).
//    The two agree to rounding, not bit for bit; which one ran depends only on the stack.
//  * Sign convention: each basis vector (column of U_B and of V_A) is flipped so that its entry
//    of largest magnitude is positive (lowest index on ties). With it, basis-dependent merges
//    such as TIES are reproducible bit for bit: single-threaded, no data-dependent parallelism.
//  * Cores are formed from the factors, never from a dense dW:
//    M_t = (U_B^T B_t)(A_t V_A), and both factors are kept beside the core. The factors are
//    the stacks' coordinates in the bases, W^T R from the same QR (stack = Q R, basis Q W).
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/low_rank.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge {

struct CoreSpace {
  Eigen::MatrixXd u_b;                 // m x p, orthonormal columns
  Eigen::MatrixXd v_a;                 // n x q, orthonormal columns
  std::vector<Eigen::MatrixXd> cores;  // one p x q matrix per expert, in input order (Cores::kFormed)
  // The same cores as factors, cores[t] = factors[t].b * factors[t].a with b = U_B^T B_t
  // (p x r_t) and a = A_t V_A (r_t x q): the rank-r_t structure SVD-based operators exploit.
  std::vector<LowRankUpdate> factors;

  // dW = U_B M V_A^T as a dense m x n matrix.
  Eigen::MatrixXd reconstruct_dense(const Eigen::MatrixXd& merged_core) const;
  // The same update as factors: B' = U_B M (m x q), A' = V_A^T (q x n).
  LowRankUpdate reconstruct_factors(const Eigen::MatrixXd& merged_core) const;
};

// Whether build_core_space forms the K dense cores, or leaves them as their factors for an
// operator that forms each when it needs it (cores stays empty).
enum class Cores { kFormed, kFactorsOnly };
CoreSpace build_core_space(const std::vector<ExpertFactors>& experts, Cores cores = Cores::kFormed);

// Orthonormal basis of the column space of `stack` (rows >= 1): thin SVD, sign convention.
Eigen::MatrixXd orthonormal_column_basis(const Eigen::MatrixXd& stack);
// Flips columns so that each column's largest-magnitude entry is positive (lowest index on ties);
// with `coordinates` (one row per basis vector), flips each flipped vector's row there too.
void apply_sign_convention(Eigen::MatrixXd& basis, Eigen::MatrixXd* coordinates = nullptr);

}  // namespace pwmerge
