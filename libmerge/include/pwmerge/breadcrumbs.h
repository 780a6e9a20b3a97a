// pwmerge/breadcrumbs.h — Model Breadcrumbs: `breadcrumbs` and `breadcrumbs-ties`.
//
// Per expert and per module (mergekit's per-tensor scope), with N entries:
//   keep = floor(d N), top = floor(gamma N); if keep + top > N, top = N - keep;
//   band(X) = X on the entries ranked top .. top + keep - 1 by magnitude (rank 0 the largest,
//             ties to the lower row-major index), 0 elsewhere
// so the `top` largest-magnitude outliers and the smallest entries are dropped and exactly
// `keep` survive, without a rescale.
//   breadcrumbs       = sum_t w_t band(M_t)
//   breadcrumbs-ties  = mergekit's consensus over band(M_t): sign elected from the weighted
//                       values, the agreeing weighted values summed (consensus.h kWeighted,
//                       kNone; mergekit's normalize: false).
// Defaults: density has none and must be given (mergekit's 1.0 would make it task
// arithmetic); gamma 0.01 (mergekit). Where gamma N < 1 no outlier is removed and the step is
// magnitude pruning: mergekit's slice [n_bot:-n_top] zeroes the whole expert there instead (a
// defect pwmerge does not reproduce). The official repository (rezazzr/breadcrumbs) works per
// row; that scope is not offered. In Core Space the band is taken over the R x R core.
// References: Davari & Belilovsky, "Model Breadcrumbs" (ECCV 2024); arcee-ai/mergekit
// mergekit/sparsify.py (magnitude_outliers), merge_methods/registry.py.
//
// Contract: deterministic; inputs one shape (asserted).
#pragma once

#include <pwmerge/operators.h>

#include <Eigen/Dense>

namespace pwmerge {

Eigen::MatrixXd breadcrumbs_band(const Eigen::MatrixXd& x, double density, double gamma);
// (keep, top) of the definition for N entries.
std::pair<Eigen::Index, Eigen::Index> breadcrumbs_counts(double density, double gamma, Eigen::Index numel);

// The registry's operators (operators.h MatrixOperator).
Eigen::MatrixXd breadcrumbs_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);
Eigen::MatrixXd breadcrumbs_ties_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge
