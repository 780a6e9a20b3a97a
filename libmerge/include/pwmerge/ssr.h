// pwmerge/ssr.h — SSR-Merge (Wei et al., ICML 2026, arXiv 2606.10617).
//
// Per module adapted by K >= 2 experts, with A_c = [A_1; ..; A_K] (R x n) and
// B_c = [B_1 .. B_K] (m x R) stacked in expert order, scale folded into B (weighted_factor_sum
// with all coefficients 1):
//   statistics from each expert k's own calibration inputs x (the layer's inputs while the
//   policy runs with expert k):  z = A_c x,  G += z z^T,  Q[block k, :] += (A_k x) z^T,  N += 1
//   router                       R = Q_bar G_bar^-1,  G_bar = G/N + ridge I,  Q_bar = Q/N
//   merged update                dW = B_c R A_c   (factors B_c R and A_c, rank R)
// B_c R is the ridge least-squares B minimising (1/N) sum_k ||B_k A_k X_k - B A_c X_k||^2 +
// ridge ||B||^2: the merged layer best reproduces each expert's output on that expert's inputs.
// A module adapted by one expert passes through; a module with no calibration tokens gets
// R = I (task arithmetic) and its diagnostics say so. lambda is applied by the compiler.
//
// Contract
//  * Statistics are sums, so any chunking and any split of the tokens over files give the same
//    result up to rounding; for one input the result is deterministic (modules in parallel, the
//    tokens of a module always in file, tensor and row order) whatever the thread count.
//  * Raw inputs are streamed in chunks of at most kSsrChunkBytes of doubles per worker:
//    memory is bounded by the chunk size and the R x n stacked A, never by the token count.
//  * The solve is a Cholesky factorisation in double; a G_bar that is not positive definite is
//    kNumeric naming the module.
//  * Statistics files are bound to one bank in one order: another expert list, order, adapter
//    file (sha256) or rank is an error naming the expert or module. Raw inputs name their
//    expert, so they fit any order of the same experts.
//  * Raw inputs are errors (naming the tensor) for an expert that does not adapt the module, for
//    fan_in_fan_out modules (their input factor is not A), and when a module has tokens for
//    some of its experts but none for another (SSR would silently drop that expert there).
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/compiler.h>
#include <pwmerge/formats/calibration.h>
#include <pwmerge/formats/json.h>
#include <pwmerge/operators.h>
#include <pwmerge/static_merge.h>

#include <Eigen/Dense>

#include <functional>
#include <map>
#include <string>
#include <vector>

namespace pwmerge {

inline constexpr std::size_t kSsrChunkBytes = 4u << 20;

using RowMatrixXd = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Sufficient statistics of one module (sums, not normalised).
struct SsrModuleStats {
  Eigen::MatrixXd g;  // R x R
  Eigen::MatrixXd q;  // R x R
  std::uint64_t tokens = 0;
};

// Accumulates the statistics of one module: one GEMM Z^T = X A_c^T per chunk of tokens.
class SsrAccumulator {
 public:
  // `a_c`: the stacked A (R x n); `block_ranks`: the rank of each block (adapting expert) in order.
  SsrAccumulator(Eigen::MatrixXd a_c, std::vector<Eigen::Index> block_ranks);
  // Adds the tokens `x` (one row per token, n columns) recorded with the expert of `block`.
  void add(std::size_t block, const Eigen::Ref<const RowMatrixXd>& x);
  const SsrModuleStats& stats() const { return stats_; }
  std::uint64_t block_tokens(std::size_t block) const { return block_tokens_[block]; }

 private:
  Eigen::MatrixXd a_c_;
  std::vector<Eigen::Index> offsets_, ranks_;
  std::vector<std::uint64_t> block_tokens_;
  SsrModuleStats stats_;
};

// The statistics of a whole bank, as `calib reduce` writes them.
struct SsrStatistics {
  std::vector<std::string> experts;        // bank order
  std::vector<std::string> expert_sha256;  // of each expert's adapter_model.safetensors
  std::map<std::string, SsrModuleStats> modules;  // modules with tokens, adapted by >= 2 experts
};

using SsrProgress = std::function<void(std::size_t done, std::size_t total)>;

// The schema a calibration file of this bank is validated against (module -> d_in, experts).
CalibrationSchema calibration_schema(const ExpertBank& bank);
// Streams raw calibration files (each CalibrationKind::kRaw) into statistics.
SsrStatistics reduce_calibration(const ExpertBank& bank, const std::vector<std::string>& raw_files, unsigned threads,
                                 const SsrProgress& progress = {});
// Reads a calibration file of either kind: raw inputs are reduced, statistics checked against the bank.
SsrStatistics load_calibration(const ExpertBank& bank, const std::string& path, unsigned threads, CalibrationKind* kind = nullptr,
                               const SsrProgress& progress = {});
// Writes a statistics file (metadata binding it to the bank) atomically: a hidden sibling,
// fsynced, renamed into place. Refuses an existing `path` unless `force` (kUsage).
void write_ssr_statistics(const SsrStatistics& stats, const std::string& path, bool force);

// The manifest record of an ssr merge of `options` with `calibration` ({file, kind, sha256}):
// what make_ssr_merge(...)->record() gives, known before the statistics are loaded.
Json ssr_merge_record(const ExpertBank& bank, const MergeOptions& options, const Json& calibration);

// R = Q_bar G_bar^-1 (R x R); kNumeric naming `module` when G_bar is not positive definite.
Eigen::MatrixXd ssr_router(const SsrModuleStats& stats, double ridge, const std::string& module);

// Output error of the update B A_c on the calibration data, from the statistics alone:
// sum_k ||B_k A_k X_k - B A_c X_k||_F^2 with B = B_c M, relative to sum_k ||B_k A_k X_k||_F^2.
double ssr_relative_output_error(const SsrModuleStats& stats, const Eigen::MatrixXd& b_c, const Eigen::MatrixXd& m,
                                 const std::vector<Eigen::Index>& block_ranks, double* target_energy = nullptr);

// SSR-Merge of every module (options.method == kSSR; validated, kUsage naming the field).
// Diagnostics per module: tokens, "router" ("ssr" | "identity: no calibration tokens" |
// "single expert: passed through") and the relative output error on the calibration data of
// ssr, ta and wa at lambda 1. Ranks: sum r_t per module (B_c R keeps the unified subspace,
// whatever m and n are). The record adds `calibration` (the file's name, kind and digest).
// `stats` must outlive the Merge.
std::unique_ptr<Merge> make_ssr_merge(const ExpertBank& bank, const SsrStatistics& stats, const MergeOptions& options,
                                      Json calibration);

// What a summary says about an SSR compile, from its module reports: "modules_without_tokens"
// (those that fell back to R = I) and "relative_output_error" of ssr, ta and wa over all
// modules (each module's error weighted by its target energy).
Json ssr_summary(const std::vector<ModuleReport>& modules);

}  // namespace pwmerge
