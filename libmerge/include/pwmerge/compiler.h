// pwmerge/compiler.h — writes merged checkpoints and merged adapters.
//
// Checkpoint output mirrors the base folder: the same shard names, the same tensor order in
// every shard, __metadata__ {"format":"pt"}; each adapted tensor becomes W0 + dW in the output
// dtype (the base's unless asked otherwise; arithmetic in fp32, dW from fp64 factors);
// every other tensor and every non-tensor file is copied byte for byte, and shards holding no
// adapted tensor are copied whole (copy_file_range: a reflink where the filesystem can).
// Adapter output is a PEFT folder whose loaded update equals dW exactly: scale 1
// (lora_alpha = r, alpha_pattern = rank_pattern where ranks differ per module), optionally
// truncated to --out-rank by SVD with the dropped energy reported.
//
// The profile's frozen files come from choose_frozen_files(): the experts' shared file (the
// normalization they were post-trained under) replaces the base's; only when no expert carries
// one does the output keep the base's.
//
// Both write a model card, README.md (model_card.h; it replaces a base's README.md), and
// pwmerge.json: tool version, merge method and parameters, lambda, sha256 of every
// input file (the whole base; of each expert the files read) and output file, the interface
// profile with the digests of every frozen tensor and file (with each file's source, "experts"
// or "base"), and each module's rank and method diagnostics (manifest.h defines the file;
// verify and inspect read it back through the same type).
//
// Several lambdas (a sweep) give one complete output per value in OUT/lambda-<value>/, from
// one computation of every module's update: lambda only scales the final dW. Shards without
// adapted tensors are then copied once per value, never re-encoded.
//
// Contract
//  * The destination (and so its staging folder) may not be, contain or lie inside any input,
//    symlinks resolved, whatever --force says (require_output_outside_inputs).
//  * Everything is written into a staging folder beside the destination, fsynced, re-checked
//    (frozen tensors of a checkpoint output compared byte for byte with the base, frozen files
//    with the copy they came from),
//    then renamed into place. On any error nothing appears at the destination.
//  * Modules are computed in parallel on `threads` workers while one writer streams tensors in
//    file order; the bytes written do not depend on `threads`. At most a small window of
//    merged tensors is held in memory at a time.
//  * The update of a module comes from `CompileRequest::merge` (merge.h), called concurrently
//    from worker threads; it must be thread-safe and deterministic.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/interface.h>
#include <pwmerge/low_rank.h>
#include <pwmerge/manifest.h>
#include <pwmerge/merge.h>

#include <functional>
#include <optional>
#include <string>
#include <vector>

namespace pwmerge {

struct CompileOptions {
  std::string out_dir;
  OutputFormat format = OutputFormat::kCheckpoint;
  OutputDtype dtype = OutputDtype::kBase;
  bool force = false;     // replace an existing destination
  unsigned threads = 0;   // 0 = hardware concurrency
  std::optional<std::int64_t> out_rank;  // adapter output only
  // Bytes of module working sets (Merge::working_set_bytes) the workers hold at once; a module
  // larger than this runs alone. Bounds memory for large banks (K = 144 in Core Space) and
  // dense weight-space merges, at the cost of running fewer such modules in parallel; 0 runs
  // one module at a time.
  std::uint64_t memory_budget = std::uint64_t{1} << 30;
  // A folder of input digests (formats/hash_cache.h), kept outside the inputs and the output;
  // empty: every input is read for its digest. Outputs never go through it.
  std::string hash_cache;

  bool is_valid(bool have_base, std::string* error) const;
  unsigned resolved_threads() const;
};

struct CompileRequest {
  const ExpertBank* bank = nullptr;
  const Checkpoint* base = nullptr;  // required for checkpoint output
  InterfaceProfile profile;
  bool interface_checks_disabled = false;
  // What is merged: each module's update in the base tensor layout before lambda, its planned
  // rank (modules of rank 0 are left out of an adapter) and the manifest's record.
  const Merge* merge = nullptr;
  // One output per value; a single value writes straight into out_dir.
  std::vector<double> lambdas = {1.0};
  // Files read besides the base and the experts (calibration data, a context file): like them,
  // never replaced or written into by the output.
  std::vector<std::string> other_inputs;
  // The base as the model card's base_model names it (a Hub id, or the folder's name).
  std::string base_model;
  // The recipe point each output records (manifest.h "recipe"), given the output's final
  // folder and its lambda; unset: none is recorded.
  std::function<Json(const std::string& folder, double lambda)> recipe_point;
  // Called from the worker threads with each module's update as written before lambda (an
  // adapter's truncated to out_rank): measurements beside the merge (proxies.h). Thread-safe.
  std::function<void(const BankModule& module, const ModuleUpdate& update)> observe_update;
};

struct VariantReport {
  double lambda = 1.0;
  std::string out_dir;
  Manifest manifest;  // as written to its pwmerge.json
};

struct CompileReport {
  std::string out_dir;
  OutputFormat format = OutputFormat::kCheckpoint;
  std::size_t merged_tensors = 0;  // per output
  std::size_t copied_tensors = 0;
  std::size_t copied_shards = 0;
  std::vector<ModuleReport> modules;  // module name order
  std::vector<VariantReport> outputs;  // one per lambda
  Json to_json() const;
};

using ProgressCallback = std::function<void(std::size_t done, std::size_t total)>;

CompileReport compile(const CompileRequest& request, const CompileOptions& options, const ProgressCallback& progress = {});

}  // namespace pwmerge
