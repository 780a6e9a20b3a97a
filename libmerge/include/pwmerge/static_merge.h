// pwmerge/static_merge.h — static merges of a whole bank, module by module.
//
// Core Space (default): load the factors of the experts that adapt the module, build its Core
// Space, merge the cores with the method and return dW = U_B M V_A^T as factors. Weight space:
// form each expert's dense dW_t and merge those (TIES on sparse trimmed copies, so memory
// scales with the kept entries). lambda is not applied here: the compiler applies each value.
//
// Contract
//  * make_static_merge() validates the options (kUsage naming the field and the constraint) and
//    returns a Merge (merge.h) that reads the bank only: thread-safe and deterministic.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/merge.h>
#include <pwmerge/operators.h>

#include <memory>

namespace pwmerge {

// Linear methods plan the summed ranks of the experts with a nonzero weight (zero-weight
// experts are left out); the others the Core Space rank.
// `base` is read by the methods that need the dense base weights (registry: needs_base, slerp;
// kUsage without it) and must be the checkpoint the bank was built with.
std::unique_ptr<Merge> make_static_merge(const ExpertBank& bank, const MergeOptions& options, const Checkpoint* base = nullptr);

// A nonlinear method's operator applied to K matrices of one shape (cores or dense updates,
// as options.space says), `weights` one coefficient per matrix (used by the methods that take
// weights), expert indices 0..K-1 and `module` keying random draws, before lambda; the
// method's diagnostics go to `diagnostics` when given. Validates `options` for K experts
// (kUsage). With `factors` (Core Space cores as CoreSpace::factors holds them, OperatorInput's
// field) the SVD-based methods take each core's SVD from them, as the compiler does. What the
// benchmarks time per module.
Eigen::MatrixXd merge_matrices(const MergeOptions& options, const std::vector<Eigen::MatrixXd>& tensors, const std::vector<double>& weights,
                               std::string_view module = "", Json* diagnostics = nullptr,
                               const std::vector<LowRankUpdate>* factors = nullptr);

// sum_t c_t B_t A_t over the experts that adapt `module`, as stacked factors
// B = [c_1 B_1 .. c_K B_K], A = [A_1; ..; A_K] in expert order; experts with c_t = 0 are left
// out (not written as zero columns). `coefficients` has one entry per bank expert.
LowRankUpdate weighted_factor_sum(const ExpertBank& bank, const BankModule& module, const std::vector<double>& coefficients);
// Its rank: the summed ranks of the experts with c_t != 0 that adapt `module`.
std::uint64_t weighted_factor_rank(const BankModule& module, const std::vector<double>& coefficients);

// The dense weight-space reference of a linear merge, sum_t c_t B_t A_t computed directly.
Eigen::MatrixXd weight_space_update(const ExpertBank& bank, const BankModule& module, const MergeOptions& options);

// What the manifest records about a static merge (lambda is recorded per output).
Json static_merge_record(const ExpertBank& bank, const MergeOptions& options);
// The inverse, for re-running a recorded merge: the options a manifest's "merge" record (with
// its "lambda") describes. Throws kFormat naming `source` and the field for a record pwmerge
// could not have written; the options are validated by make_static_merge / make_ssr_merge.
MergeOptions merge_options_from_record(const InputJson& record, const std::string& source);

}  // namespace pwmerge
