// pwmerge/cart.h — CART, centered arithmetic with rank-reduced task vectors: `cart`.
//
//   avg   = (1/T) sum_t M_t                        (unweighted, over the T experts adapting the module)
//   k     = ceil(rank_fraction * min(rows, cols))  (the double product, as Python's math.ceil)
//   CART  = avg + beta * sum_t SVD_k(M_t - avg)    (SVD_k: the best rank-k approximation, in double)
// and the compiler's lambda then scales the whole of it, the average included, as the Core
// Space authors' code does. Defaults are that code's: rank_fraction 0.04, beta 0.1. With two
// experts the deviations cancel and CART is the average for any k; k >= min(rows, cols) also
// gives the average. Core Space and weight space agree when the same k is used (the truncated
// SVD is equivariant under the orthonormal bases), but the default k differs: it is taken from
// the R x R core in Core Space and from min(m, n) in weight space; the manifest reports k.
// References: Choi et al., "Revisiting Weight Averaging for Model Merging" (arXiv 2412.12153);
// apanariello4/core-space-merging task_merger.py (get_cart_delta_w).
//
// Contract: deterministic (thin_svd of nonlinear_operators.h); inputs one shape (asserted). Cores
// left as their factors (MethodInfo::cores_from_factors) are formed twice, for the average and
// for each deviation, and never held together; the bits are the held cores'.
#pragma once

#include <pwmerge/operators.h>

#include <Eigen/Dense>

namespace pwmerge {

Eigen::Index cart_rank(double rank_fraction, Eigen::Index rows, Eigen::Index cols);
Eigen::MatrixXd cart_merge(const std::vector<Eigen::MatrixXd>& tensors, double rank_fraction, double beta, Json* diagnostics = nullptr);

// The registry's operator (operators.h MatrixOperator).
Eigen::MatrixXd cart_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge
