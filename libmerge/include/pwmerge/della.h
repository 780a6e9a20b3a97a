// pwmerge/della.h — DELLA (MagPrune): `della` and `della-ties`.
//
// Per row of each expert's matrix (n entries), rank the magnitudes ascending, r = 1..n (ties:
// the lower column index ranks lower), and keep entry i with probability
//   p_i = (d - eps) + 2 eps (r_i - 1) / (n - 1)          (p = d when n = 1)
// so the smallest gets d - eps, the largest d + eps and the row's mean is d; a survivor is
// rescaled by 1/p_i (the DELLA paper's unbiased rescale), the rest are 0. u ~ U[0, 1) from
// counter_rng.h, kept iff u < p_i.
//   della       = sum_t w_t magprune(M_t)                       (mergekit's della_linear)
//   della-ties  = mergekit's consensus over magprune(M_t): sign elected from the weighted values,
//                 the agreeing weighted values divided by their summed weights (consensus.h
//                 kWeighted, kAgreeingWeights; mergekit's `della`, normalize: true)
// Naming: pwmerge's `della` is the linear variant and `della-ties` the elected one, as for dare
// and breadcrumbs; mergekit calls them della_linear and della.
// Parameters: density has no default (mergekit's 1.0 is a no-op) and must be given; epsilon
// 0.15 (mergekit); d - eps and d + eps must both lie in (0, 1) unless d = 1, which draws
// nothing. rescale = l1 gives mergekit's current rescale (an L1-norm match), none no rescale. In Core Space the rows
// are those of M_t (U_B directions); in weight space those of dW_t (output channels).
// References: Deep et al., "DELLA-Merging" (2024; declare-lab/della sparsify.py rank_magnitude);
// arcee-ai/mergekit mergekit/sparsify.py (della_magprune).
//
// Contract: draws keyed as counter_rng.h says; inputs one shape (asserted).
#pragma once

#include <pwmerge/counter_rng.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <string>

namespace pwmerge {

// The keep probability of every entry of `x`, row by row.
Eigen::MatrixXd della_keep_probabilities(const Eigen::MatrixXd& x, double density, double epsilon);
// magprune(X) with the draws of `stream`; `kept` gets the number kept.
// `rescale` other than kInverse: mergekit's L1-norm match, or none (operators.h Rescale).
Eigen::MatrixXd della_drop(const Eigen::MatrixXd& x, double density, double epsilon, const CounterStream& stream,
                           Eigen::Index* kept = nullptr, Rescale rescale = Rescale::kInverse);
// "" when (density, epsilon) is usable, else the library's message naming both.
std::string della_window_problem(double density, double epsilon);

// The registry's operators (operators.h MatrixOperator).
Eigen::MatrixXd della_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);
Eigen::MatrixXd della_ties_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge
