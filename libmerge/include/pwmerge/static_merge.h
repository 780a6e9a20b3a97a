// pwmerge/static_merge.h — static merges of a whole bank, module by module, in Core Space.
//
// For each module: load the factors of the experts that adapt it, build its Core Space, merge
// the cores with the operator, and return dW = U_B M V_A^T as factors (lambda included).
//
// Contract
//  * The returned provider is thread-safe (reads the bank only) and deterministic.
//  * Options are validated on construction (kUsage naming the field).
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/operators.h>

#include <functional>

namespace pwmerge {

using UpdateProvider = std::function<LowRankUpdate(const BankModule&)>;

UpdateProvider core_space_update(const ExpertBank& bank, const MergeOptions& options);

// The dense weight-space reference: lambda-scaled sum_t c_t B_t A_t computed directly. Used by
// tests and benchmarks to check Core Space against the definition.
Eigen::MatrixXd weight_space_update(const ExpertBank& bank, const BankModule& module, const MergeOptions& options);

// What the manifest records about a static merge.
Json static_merge_record(const ExpertBank& bank, const MergeOptions& options);

}  // namespace pwmerge
