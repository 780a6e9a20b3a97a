// pwmerge/magnitude_prune.h — magnitude pruning, PEFT's `magnitude_prune` combination.
//
//   MP(M_1..M_K) = sum_t w_t trim_d(M_t)
//
// trim_d keeps exactly floor(d * numel) entries of largest magnitude of each expert's matrix
// (the Core Space core M_t by default, the dense dW_t in weight space), ties to the lower
// row-major index (PEFT's torch.topk breaks them arbitrarily), and zeroes the rest. No rescale
// and no sign election: it is TIES's trim followed by task arithmetic. Defaults: density 0.2
// (pwmerge's, as for ties; PEFT has none), weights 1. density 1 is task arithmetic.
// Reference: huggingface/peft src/peft/utils/merge_utils.py (magnitude_prune, prune).
//
// Contract: deterministic; inputs of one shape (asserted); `weights` has one entry per matrix.
#pragma once

#include <pwmerge/formats/json.h>
#include <pwmerge/operators.h>

#include <Eigen/Dense>

#include <vector>

namespace pwmerge {

struct MagnitudePruneStats {
  double kept_fraction_per_expert = 0;  // floor(d numel) / numel
  double output_nonzero_fraction = 0;   // nonzero merged entries / numel
  Json to_json() const;
};

Eigen::MatrixXd magnitude_prune_merge(const std::vector<Eigen::MatrixXd>& tensors, const std::vector<double>& weights, double density,
                                      MagnitudePruneStats* stats);
// The registry's operator (operators.h MatrixOperator).
Eigen::MatrixXd magnitude_prune_operator(const OperatorInput& input, const MergeOptions& options, Json* diagnostics);

}  // namespace pwmerge
