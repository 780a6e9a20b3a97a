// pwmerge/dare.h — DARE (drop and rescale): `dare` and `dare-ties`.
//
//   drop(X)_ij = X_ij / d   if u_ij < d,   else 0        u_ij ~ U[0, 1) from counter_rng.h
//   dare       = sum_t w_t drop(M_t)
//   dare-ties  = TIES's election and disjoint mean (consensus.h kUnweightedMass or Count,
//                kCount) over drop(M_t): the sign is elected and agreement tested on the
//                unweighted dropped values, and the weighted sum of the agreeing ones is
//                divided by their count — PEFT's dare_ties, pwmerge's ties with its trim
//                replaced by the drop.
// Each entry of each expert is kept independently with probability d (density) and rescaled by
// 1/d, so E[dare] = sum_t w_t M_t (task arithmetic) in any basis; a realisation is basis-
// dependent, and Core Space and weight space draw different masks. Defaults: density 0.7 (drop
// rate 0.3, the Core Space authors' default), seed 0, weights 1. d = 1 draws nothing: dare is
// then task arithmetic and dare-ties ties without a trim. The rescale is the DARE paper's and
// PEFT's 1/d; rescale = l1 gives mergekit's current default (one factor per expert matching its
// L1 norm, sparsify.py rescale_sum), rescale = none no rescale.
// References: Yu et al., "Language Models are Super Mario" (ICML 2024; yule-BUAA/MergeLM);
// huggingface/peft src/peft/utils/merge_utils.py (random_pruning, dare_linear, dare_ties).
//
// Contract: the mask of (seed, module, expert, space) is a pure function of them (counter_rng.h),
// so outputs do not depend on threads, module order or lambda; inputs one shape (asserted).
#pragma once

#include <pwmerge/counter_rng.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

namespace pwmerge {

// drop(X) with the draws of `stream`; density in (0, 1]. `kept`, when given, gets the number of
// entries kept.
// `rescale` other than kInverse: mergekit's L1-norm match, or none (operators.h Rescale).
Eigen::MatrixXd dare_drop(const Eigen::MatrixXd& x, double density, const CounterStream& stream, Eigen::Index* kept = nullptr,
                          Rescale rescale = Rescale::kInverse);

// The registry's operators (operators.h MatrixOperator).
Eigen::MatrixXd dare_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);
Eigen::MatrixXd dare_ties_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge
