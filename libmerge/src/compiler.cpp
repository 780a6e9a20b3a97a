#include <pwmerge/compiler.h>

#include <pwmerge/cancel.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/hash_cache.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/safetensors_writer.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/operators.h>
#include <pwmerge/version.h>

#include "concatenated_adapter.h"
#include "fold.h"
#include "gemm.h"
#include "interface_proof.h"
#include "lookahead.h"
#include "memory_budget.h"
#include "model_card.h"
#include "output_plan.h"
#include "thread_pool.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <future>
#include <map>
#include <set>
#include <unordered_map>

#include <sys/stat.h>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

using detail::Buffer;
using detail::FoldTerm;
using detail::read_weights;
using detail::require_finite;
using detail::RowMajorF;

// sha256 of every listed file, from `known` (digests taken while writing, or of the identical
// input a file was copied from) where possible, otherwise read in parallel on the pool.
std::vector<FileRecord> hash_files(detail::ThreadPool& pool, const std::string& folder, const std::vector<std::string>& relative,
                                   const std::unordered_map<std::string, std::string>& known) {
  std::vector<std::future<std::string>> digests;
  for (const auto& rel : relative) {
    const std::string path = (fs::path(folder) / rel).string();
    const auto it = known.find(path);
    if (it != known.end()) {
      std::promise<std::string> ready;
      ready.set_value(it->second);
      digests.push_back(ready.get_future());
    } else {
      digests.push_back(pool.submit([path] { return sha256_file(path); }));
    }
  }
  std::vector<FileRecord> records;
  for (std::size_t i = 0; i < relative.size(); ++i)
    records.push_back({relative[i], fs::file_size(fs::path(folder) / relative[i]), digests[i].get()});
  return records;
}

// A matrix expression as row-major F32 bytes, cast element by element (no intermediate copy).
template <typename Expr>
Buffer encode_f32(const Eigen::MatrixBase<Expr>& m) {
  Buffer out(static_cast<std::size_t>(m.size()) * 4);
  Eigen::Map<RowMajorF>(reinterpret_cast<float*>(out.data.get()), m.rows(), m.cols()) = m.template cast<float>();
  return out;
}

// The update as the factors an adapter stores (truncated when asked; dense updates need a rank).
LowRankUpdate adapter_update(const BankModule& module, const ModuleUpdate& merged, const CompileOptions& options, TruncationReport* truncation) {
  if (merged.is_dense()) {
    if (!options.out_rank)
      throw_error(ErrorCategory::kUsage, module.module,
                  "this weight-space merge gives a full-rank update; pass --out-rank N to store it as an adapter");
    return truncate_dense(merged.dense, *options.out_rank, truncation);
  }
  return options.out_rank ? truncate_update(merged.low_rank, *options.out_rank, truncation) : merged.low_rank;
}

// Rank of a module's merged update as compile() will write it (shapes must be known up front).
std::int64_t planned_rank(const BankModule& module, const CompileRequest& request, const CompileOptions& options) {
  const auto rank = static_cast<std::int64_t>(request.merge->rank(module));
  return options.out_rank ? std::min(rank, *options.out_rank) : rank;
}

// Per-variant bytes of one module: folded tensors (checkpoint) or factor pairs (adapter). A
// sweep's checkpoint keeps W0 and the update instead (8 bytes a weight, not 2 per lambda), and
// each variant's writer folds its own (Compilation::write_checkpoints).
struct ModuleResult {
  std::vector<Buffer> tensors;  // checkpoint of one lambda
  std::unique_ptr<float[]> w0;  // checkpoint sweep: W0 and the term every lambda folds
  std::optional<FoldTerm> term;
  std::vector<detail::FactorBytes> factors;  // adapter: (lora_A, lora_B) per variant
  ModuleReport report;
};

// Writing the digest cache must not change an input, and the output replaces its folder whole.
void require_cache_outside(const std::string& cache, const std::string& out_dir, const CompileRequest& request) {
  std::vector<std::string> folders = request.other_inputs;
  if (request.base) folders.push_back(request.base->folder());
  for (const auto& e : request.bank->experts()) folders.push_back(e.folder());
  folders.push_back(out_dir);
  std::error_code ec;
  const fs::path at = fs::weakly_canonical(fs::absolute(cache), ec);
  if (ec) throw_error(ErrorCategory::kIo, cache, "cannot resolve the digest cache path: " + ec.message());
  for (const auto& folder : folders) {
    const fs::path f = fs::weakly_canonical(fs::absolute(folder), ec);
    if (ec) continue;
    const fs::path rel = at.lexically_relative(f);
    if (!rel.empty() && *rel.begin() != "..")
      throw_error(ErrorCategory::kUsage, cache, "the digest cache lies inside " + folder + "; keep it outside the inputs and the output");
  }
}

class Compilation {
 public:
  Compilation(const CompileRequest& request, const CompileOptions& options, const ProgressCallback& progress)
      : request_(request), options_(options), progress_(progress), pool_(options.resolved_threads()) {
    // pool_ is the last member: destroyed first, it discards queued modules and joins the
    // running ones while everything they read is still alive (an error or an interrupt).
    for (const auto& m : request.bank->modules()) by_tensor_.emplace(m.base_tensor, &m);
    if (request.base) base_files_ = regular_files_below(request.base->folder());  // listed once per run
    frozen_files_ = choose_frozen_files(request.profile, request.base ? &request.base->folder() : nullptr, request.bank->expert_pointers());
    if (!options.hash_cache.empty()) {
      require_cache_outside(options.hash_cache, options.out_dir, request);
      hash_cache_.emplace(options.hash_cache);
    }
    // A sweep's writers run on threads of their own, as many as the workers (their fold buffers
    // are thread_local: they go with the pool).
    if (request.lambdas.size() > 1) writer_pool_.emplace(std::min<std::size_t>(request.lambdas.size(), pool_.size()));
    // Modules in flight: a sweep's result holds W0 and the update's product as float (8 bytes a
    // weight) while its writers fold, so fewer of them; dense m x n double updates (weight-space
    // merges): one per worker.
    window_ = request.merge->dense_updates()  ? pool_.size()
              : request.lambdas.size() > 1 ? pool_.size() + 1
                                           : 2 * static_cast<std::size_t>(pool_.size());
  }

  CompileReport run() {
    const std::vector<InputState> inputs_at_start = input_states();
    // Every input folder and file, each file also by its resolved target (a Hugging Face cache
    // snapshot links into ../../blobs/, which an output must not replace either).
    std::vector<std::string> input_paths = request_.other_inputs;
    if (request_.base) input_paths.push_back(request_.base->folder());
    for (const auto& e : request_.bank->experts()) input_paths.push_back(e.folder());
    for (const auto& st : inputs_at_start) input_paths.push_back(st.path);
    require_output_outside_inputs(options_.out_dir, input_paths);
    StagedDirectory stage(options_.out_dir, options_.force);
    report_.out_dir = options_.out_dir;
    report_.format = options_.format;
    for (const double lambda : request_.lambdas) {
      const std::string relative = request_.lambdas.size() == 1 ? "" : lambda_folder_name(lambda);
      variants_.push_back({lambda, relative, fs::path(stage.staging()) / relative});
    }
    // The inputs are hashed on a thread of their own while the outputs are computed and
    // written (the writer is mostly waiting on I/O); files copied verbatim then take the
    // digest of their source. If writing fails, the hashing thread is joined before unwinding.
    std::future<HashedInputs> hashing = std::async(std::launch::async, [this] { return hash_inputs(); });
    struct JoinOnExit {
      std::future<HashedInputs>& f;
      ~JoinOnExit() { if (f.valid()) f.wait(); }
    } join_on_exit{hashing};
    if (options_.format == OutputFormat::kCheckpoint) write_checkpoints(stage);
    else write_adapters(stage);
    for (const auto& v : variants_) copy_frozen_files(stage, v);
    HashedInputs hashed = hashing.get();
    for (auto& [path, digest] : hashed.digests) digests_.emplace(path, std::move(digest));
    for (const auto& [source, destination] : copies_)
      if (const auto it = digests_.find(source); it != digests_.end()) digests_[destination] = it->second;
    std::sort(report_.modules.begin(), report_.modules.end(),
              [](const ModuleReport& a, const ModuleReport& b) { return a.module < b.module; });
    for (const auto& v : variants_) report_.outputs.push_back(write_manifest(stage, v, hashed, prove_interface(v)));
    // The manifest's digests were taken from the files as they are now; had one been replaced
    // or rewritten since the run began, the output would hold other bytes than it claims.
    const std::vector<InputState> inputs_at_end = input_states();
    for (std::size_t i = 0; i < inputs_at_start.size(); ++i)
      if (!(inputs_at_end[i] == inputs_at_start[i]))
        throw_error(ErrorCategory::kIo, inputs_at_start[i].path, "changed during the merge (replaced, resized or rewritten); nothing was written, run again");
    stage.commit();
    for (auto& out : report_.outputs)
      out.out_dir = out.out_dir.empty() ? options_.out_dir : (fs::path(options_.out_dir) / out.out_dir).lexically_normal().string();
    return std::move(report_);
  }

 private:
  struct Variant {
    double lambda;
    std::string relative;  // "" or lambda-<value>
    fs::path folder;       // inside the stage
  };

  std::string path_in(StagedDirectory& stage, const Variant& v, const std::string& file) {
    return stage.path_for(v.relative.empty() ? file : v.relative + "/" + file);
  }

  // Copies and text files written through these two record their digests for the manifest.
  void copy(const std::string& source, const std::string& destination) {
    copy_file_verbatim(source, destination);
    copies_.emplace_back(source, destination);  // takes the source's digest once inputs are hashed
  }
  void text(const std::string& destination, const std::string& content) {
    digests_[destination] = write_text_file_hashed(destination, content);
  }

  // step(v) for every variant of a sweep. Each variant's file is written and hashed in order by
  // its own writer; the writers are independent, so with several variants they run side by side
  // on writer_pool_ (writing and hashing ten files on one thread was most of a sweep). Waits
  // for every step before returning or rethrowing the first error.
  template <typename Step>
  void for_each_variant(Step&& step) {
    if (!writer_pool_) {
      for (std::size_t v = 0; v < variants_.size(); ++v) step(v);
      return;
    }
    std::vector<std::future<void>> steps;
    steps.reserve(variants_.size());
    for (std::size_t v = 0; v < variants_.size(); ++v) steps.push_back(writer_pool_->submit([&step, v] { step(v); }));
    for (auto& f : steps) f.wait();
    for (auto& f : steps) f.get();
  }

  void tick() {
    ++done_modules_;
    if (progress_) progress_(done_modules_, request_.bank->modules().size());
  }

  // W0 is read and decoded once per module, and the update's product formed once, whatever the
  // number of lambdas: each variant is one pass over both (FoldTerm), by the worker for a single
  // lambda, by each variant's writer in a sweep.
  // std::bad_alloc names nothing; a module that does not fit in memory is named with its size.
  template <typename F>
  static ModuleResult naming_memory_failures(const BankModule& module, F&& work) {
    try {
      return work();
    } catch (const std::bad_alloc&) {
      throw Error(ErrorCategory::kIo, "", module.base_tensor, Error::kNoOffset,
                  "out of memory merging this module: its weights alone take " + std::to_string(module.rows * module.cols * 4) +
                      " bytes as float (fewer --threads hold fewer modules at once)");
    }
  }

  ModuleResult fold_all(const BankModule& module, Dtype dtype) const {
    return naming_memory_failures(module, [&] { return fold_all_unchecked(module, dtype); });
  }
  ModuleResult factors_all(const BankModule& module) const {
    return naming_memory_failures(module, [&] { return factors_all_unchecked(module); });
  }

  ModuleResult fold_all_unchecked(const BankModule& module, Dtype dtype) const {
    throw_if_cancelled();
    const auto hold = budget_.hold(request_.merge->working_set_bytes(module));
    throw_if_cancelled();
    ModuleUpdate update = request_.merge->update(module);
    if (request_.observe_update) request_.observe_update(module, update);
    ModuleResult r;
    r.report = {module.module, update.is_dense() ? static_cast<std::int64_t>(std::min(module.rows, module.cols)) : update.low_rank.rank(),
                0.0, update.diagnostics};
    r.w0 = read_weights(*request_.base, module);
    r.term.emplace(module, std::move(update));
    if (variants_.size() == 1) {
      r.tensors.push_back(r.term->fold(std::span<const float>(r.w0.get(), module.rows * module.cols), *request_.bank, module, variants_[0].lambda, dtype));
      r.w0.reset();
      r.term.reset();
    }
    return r;
  }

  ModuleResult factors_all_unchecked(const BankModule& module) const {
    throw_if_cancelled();
    const auto hold = budget_.hold(request_.merge->working_set_bytes(module));
    throw_if_cancelled();
    ModuleResult r = concatenation_ && !options_.out_rank && !request_.observe_update ? concatenated_factors(module) : merged_factors(module);
    // Checked on the float bytes to be written: no second cast of the factors.
    for (const auto& [a, b] : r.factors)
      for (const auto* bytes : {&a, &b})
        require_finite(*request_.bank, module,
                       std::span<const float>(reinterpret_cast<const float*>(bytes->data.get()), bytes->size / sizeof(float)), Dtype::kF32);
    return r;
  }

  // The general route: the merge's update in double, truncated when asked, scaled per lambda.
  ModuleResult merged_factors(const BankModule& module) const {
    const ModuleUpdate merged = request_.merge->update(module);
    TruncationReport truncation;
    const LowRankUpdate update = adapter_update(module, merged, options_, &truncation);
    // Merge::rank() and Merge::update() disagreeing is a bug in the method, not an input problem.
    PWM_ASSERT(update.rank() == planned_rank(module, request_, options_));
    if (request_.observe_update) {
      ModuleUpdate written;
      written.low_rank = update;
      request_.observe_update(module, written);
    }
    ModuleResult r;
    r.report = {module.module, update.rank(), truncation.dropped_energy_fraction, merged.diagnostics};
    for (const auto& v : variants_) {
      // PEFT's convention: Linear stores lora_B [out, k] @ lora_A [k, in]; Conv1D the transpose.
      const auto b = v.lambda * update.b;
      if (module.fan_in_fan_out) r.factors.emplace_back(encode_f32(b.transpose()), encode_f32(update.a.transpose()));
      else r.factors.emplace_back(encode_f32(update.a), encode_f32(b));
    }
    return r;
  }

  // A concatenation merge without truncation: the same bytes, straight from the experts' files.
  ModuleResult concatenated_factors(const BankModule& module) const {
    const std::int64_t rank = planned_rank(module, request_, options_);
    ModuleResult r;
    // One pair per lambda, in the variants' order (they are made from request_.lambdas).
    r.factors = detail::concatenated_adapter_factors(*request_.bank, module, *concatenation_, request_.lambdas);
    // Merge::rank() and the coefficients disagreeing is a bug in the method.
    PWM_ASSERT(r.factors.front().first.size + r.factors.front().second.size ==
               static_cast<std::uint64_t>(rank) * (module.rows + module.cols) * sizeof(float));
    r.report = {module.module, rank, 0.0, {}};
    return r;
  }

  void write_checkpoints(StagedDirectory& stage) {
    const Checkpoint& base = *request_.base;
    std::uint64_t total_data = 0;
    bool dtype_changed = false;
    for (std::size_t s = 0; s < base.shards().size(); ++s) {
      const SafetensorsFile& shard = base.shards()[s];
      const std::string& shard_name = base.shard_names()[s];
      const detail::ShardPlan plan = detail::plan_shard(shard, by_tensor_, options_.dtype);
      total_data += plan.data_bytes();
      dtype_changed = dtype_changed || plan.dtype_changed;
      if (plan.copied_whole()) {
        for (const auto& v : variants_) copy(shard.path(), path_in(stage, v, shard_name));
        report_.copied_shards += 1;
        report_.copied_tensors += shard.tensors().size();
        continue;
      }
      std::map<std::string, std::string> metadata = shard.metadata();
      metadata["format"] = "pt";
      std::vector<std::unique_ptr<SafetensorsWriter>> writers;
      for (const auto& v : variants_) writers.push_back(std::make_unique<SafetensorsWriter>(path_in(stage, v, shard_name), plan.tensors, metadata));
      // The merged tensors in file order, computed a bounded window ahead of the writers.
      const std::vector<std::size_t>& jobs = plan.merged_positions;
      detail::Lookahead<ModuleResult> ahead(pool_, jobs.size(), window_,
                                            [&](std::size_t k) { return fold_all(*plan.merged[jobs[k]], plan.tensors[jobs[k]].dtype); });
      std::size_t next_job = 0;
      for (std::size_t i = 0; i < plan.tensors.size(); ++i) {
        throw_if_cancelled();
        const TensorInfo& t = shard.tensors()[i];
        if (plan.merged[i]) {
          ModuleResult result = ahead.take(next_job++);
          if (result.term) {
            const BankModule& module = *plan.merged[i];
            const Dtype dtype = plan.tensors[i].dtype;  // the output's
            const std::span<const float> w0(result.w0.get(), module.rows * module.cols);
            for_each_variant([&](std::size_t v) {
              // One buffer per writer thread, reused from module to module and grown without
              // zero-filling (vector::resize would, whenever a larger module follows a smaller).
              thread_local Buffer folded(0);
              const std::size_t bytes = w0.size() * (dtype_bits(dtype) / 8);
              if (folded.size < bytes) folded = Buffer(bytes);
              const std::span<std::byte> out(folded.data.get(), bytes);
              result.term->fold(w0, out, *request_.bank, module, variants_[v].lambda, dtype);
              writers[v]->write_tensor(t.name, out);
            });
          } else {
            writers.front()->write_tensor(t.name, result.tensors.front().span());
          }
          report_.merged_tensors += 1;
          report_.modules.push_back(std::move(result.report));
          tick();
        } else {
          for_each_variant([&](std::size_t v) { writers[v]->copy_tensor(t.name, shard, t); });
          report_.copied_tensors += 1;
        }
      }
      for_each_variant([&](std::size_t v) { writers[v]->finish(); });
      for (std::size_t v = 0; v < writers.size(); ++v) digests_[path_in(stage, variants_[v], shard_name)] = writers[v]->sha256();
    }
    if (base.sharded()) {
      const std::string index_source = (fs::path(base.folder()) / kIndexFileName).string();
      std::string rewritten;
      if (dtype_changed) {
        // Keep the base's index (unknown keys included) and correct total_size. Keys come out
        // sorted, as transformers writes them (json.dumps(..., sort_keys=True)).
        InputJson index = read_json_file(index_source);
        index["metadata"]["total_size"] = total_data;
        rewritten = index.dump(2) + "\n";
      }
      for (const auto& v : variants_) {
        const std::string out = path_in(stage, v, std::string(kIndexFileName));
        if (dtype_changed) text(out, rewritten);
        else copy(index_source, out);
      }
    }
    std::set<std::string> handled(base.shard_names().begin(), base.shard_names().end());
    handled.emplace(kIndexFileName);
    handled.emplace(kManifestName);
    handled.emplace(detail::kModelCardName);  // the merge's card replaces the base's
    for (const auto& f : frozen_files_) handled.insert(f.file);  // copied by copy_frozen_files
    for (const auto& rel : base_files_)
      if (!handled.count(rel))
        for (const auto& v : variants_) copy((fs::path(base.folder()) / rel).string(), path_in(stage, v, rel));
  }

  void write_adapters(StagedDirectory& stage) {
    const auto& modules = request_.bank->modules();
    const detail::AdapterPlan plan =
        detail::plan_adapter(modules, [this](const BankModule& m) { return planned_rank(m, request_, options_); });
    for (std::size_t i = 0; i < plan.rank_zero.size(); ++i) tick();
    std::vector<std::unique_ptr<SafetensorsWriter>> writers;
    for (const auto& v : variants_)
      writers.push_back(std::make_unique<SafetensorsWriter>(path_in(stage, v, std::string(kAdapterWeightsName)), plan.tensors));
    // Modules in the order the writers first need them, computed a bounded window ahead; a
    // result is held from its first tensor (A or B) until its second is written.
    const std::vector<std::size_t>& order = plan.module_order;
    detail::Lookahead<ModuleResult> ahead(pool_, order.size(), window_, [&](std::size_t k) { return factors_all(modules[order[k]]); });
    std::map<std::size_t, ModuleResult> held;  // module -> its result, until both tensors are written
    std::size_t next_job = 0;
    for (const auto& p : plan.tensors) {
      throw_if_cancelled();
      const auto [mi, is_a] = plan.tensor_module.at(p.name);
      auto it = held.find(mi);
      const bool first_tensor = it == held.end();
      if (first_tensor) {
        PWM_ASSERT(order[next_job] == mi);
        it = held.emplace(mi, ahead.take(next_job++)).first;
      }
      const ModuleResult& r = it->second;
      for (std::size_t v = 0; v < writers.size(); ++v) writers[v]->write_tensor(p.name, (is_a ? r.factors[v].first : r.factors[v].second).span());
      if (first_tensor) continue;
      report_.modules.push_back(r.report);
      report_.merged_tensors += 1;
      held.erase(it);
      tick();
    }
    for (std::size_t v = 0; v < writers.size(); ++v) {
      writers[v]->finish();
      digests_[path_in(stage, variants_[v], std::string(kAdapterWeightsName))] = writers[v]->sha256();
    }

    std::vector<std::pair<std::string, std::int64_t>> ranks;
    for (const auto& m : report_.modules) ranks.emplace_back(m.module, m.rank);
    const Json config = scale_one_adapter_config(std::move(ranks), plan.fan_in_fan_out, request_.bank->experts().front().config());
    for (const auto& v : variants_) text(path_in(stage, v, std::string(kAdapterConfigName)), config.dump(2) + "\n");
  }

  // The frozen files an output carries (the experts' shared normalization, else the base's);
  // they travel with an adapter too, so the runtime loads the normalization it was trained with.
  void copy_frozen_files(StagedDirectory& stage, const Variant& v) {
    for (const auto& f : frozen_files_) copy(f.path, path_in(stage, v, f.file));
  }

  InterfaceRecord prove_interface(const Variant& v) {
    const InterfaceProfile& profile = request_.profile;
    InterfaceRecord proof;
    proof.profile = profile;
    proof.checks_enforced = !request_.interface_checks_disabled;
    if (profile.empty()) {
      proof.verified = true;
      return proof;
    }
    std::vector<std::string>& problems = proof.problems;
    auto add = [&problems](std::vector<std::string> found) { problems.insert(problems.end(), found.begin(), found.end()); };
    if (request_.base) {
      if (!base_frozen_digests_) base_frozen_digests_ = frozen_tensor_digests(profile, *request_.base);
      proof.frozen_tensors = *base_frozen_digests_;
      if (options_.format == OutputFormat::kCheckpoint)
        add(detail::frozen_tensor_problems(profile, *request_.base, Checkpoint::open(v.folder.string())));
    } else {
      // Adapter merged without a base: the proof is that no LoRA touches a frozen tensor.
      std::vector<std::string> adapted;
      for (const auto& m : request_.bank->modules()) adapted.push_back(m.base_tensor);
      add(detail::frozen_lora_problems(profile, adapted));
    }
    if (request_.interface_checks_disabled)  // the checks did not refuse them, so the manifest says it
      for (const auto& a : compare_frozen_files(profile, request_.bank->expert_pointers()))
        if (!a.shared()) problems.push_back("the experts do not share one " + a.file);
    for (const auto& f : frozen_files_) {
      const std::string expected = sha256_file(f.path);
      const bool experts = f.source == FrozenFileSource::kExperts;
      add(detail::frozen_file_problems(v.folder / f.file, f.file, expected, experts ? "experts' copy" : "base's copy"));
      proof.frozen_files.push_back({f.file, expected, f.source});
    }
    if (!problems.empty() && !request_.interface_checks_disabled)
      throw_error(ErrorCategory::kInterface, options_.out_dir, "output would change the frozen action interface: " + problems.front());
    proof.verified = problems.empty();
    return proof;
  }

  // Identity and version of an input file: device, inode, size and modification time.
  struct InputState {
    std::string path;
    std::uint64_t device = 0, inode = 0, size = 0;
    std::int64_t mtime_ns = 0;
    bool exists = false;
    bool operator==(const InputState& o) const {
      return exists == o.exists && device == o.device && inode == o.inode && size == o.size && mtime_ns == o.mtime_ns;
    }
  };
  std::vector<InputState> input_states() const {
    std::vector<std::string> paths;
    if (request_.base)
      for (const auto& rel : base_files_) paths.push_back((fs::path(request_.base->folder()) / rel).string());
    for (const auto& e : request_.bank->experts()) {
      paths.push_back((fs::path(e.folder()) / kAdapterConfigName).string());
      paths.push_back(e.weights().path());
      for (const auto& f : frozen_files_)
        if (f.source == FrozenFileSource::kExperts) paths.push_back((fs::path(e.folder()) / f.file).string());
    }
    std::vector<InputState> out;
    for (auto& p : paths) {
      InputState st;
      st.path = std::move(p);
      struct stat s {};
      if (::stat(st.path.c_str(), &s) == 0) {
        st.exists = true;
        st.device = static_cast<std::uint64_t>(s.st_dev);
        st.inode = static_cast<std::uint64_t>(s.st_ino);
        st.size = static_cast<std::uint64_t>(s.st_size);
        st.mtime_ns = static_cast<std::int64_t>(s.st_mtim.tv_sec) * 1'000'000'000 + s.st_mtim.tv_nsec;
      }
      out.push_back(std::move(st));
    }
    return out;
  }

  struct HashedInputs {
    std::optional<std::vector<FileRecord>> base;
    std::vector<ExpertInputRecord> experts;
    std::unordered_map<std::string, std::string> digests;  // absolute path -> sha256
    std::vector<std::string> from_cache;                    // Manifest::digests_from_cache
  };
  // Reads only the inputs (never digests_ or the pool, which the writer uses meanwhile).
  HashedInputs hash_inputs() const {
    HashedInputs out;
    // `label`: how the manifest names the folder in digests_from_cache ("base", "experts/NAME").
    auto hash_listed = [this, &out](const std::string& folder, const std::vector<std::string>& relative, const std::string& label) {
      std::vector<FileRecord> list;
      for (const auto& rel : relative) {
        const fs::path path = fs::path(folder) / rel;
        HashCache::Digest digest = hash_cache_ ? hash_cache_->digest(path.string()) : HashCache::Digest{sha256_file(path.string()), false};
        if (digest.from_cache) out.from_cache.push_back(label + "/" + rel);
        list.push_back({rel, fs::file_size(path), digest.sha256});
        out.digests[path.string()] = std::move(digest.sha256);
      }
      return list;
    };
    // The whole base is copied, so all of it is an input; of an expert (often a trainer's run
    // folder, with checkpoints and logs beside the adapter) only the files pwmerge reads.
    if (request_.base) out.base = hash_listed(request_.base->folder(), base_files_, "base");
    for (const auto& e : request_.bank->experts()) {
      std::vector<std::string> read = {std::string(kAdapterConfigName), std::string(kAdapterWeightsName)};
      std::error_code ec;
      for (const auto& file : request_.profile.frozen_files)
        if (fs::exists(fs::path(e.folder()) / file, ec)) read.push_back(file);
      std::sort(read.begin(), read.end());
      out.experts.push_back({e.name(), hash_listed(e.folder(), read, "experts/" + e.name())});
    }
    return out;
  }

  VariantReport write_manifest(StagedDirectory& stage, const Variant& v, const HashedInputs& inputs, InterfaceRecord interface) {
    VariantReport out;
    out.lambda = v.lambda;
    out.out_dir = v.relative;
    Manifest& m = out.manifest;
    m.tool_version = kVersion;
    m.tool_commit = kGitCommit;
    m.format = options_.format;
    m.dtype = options_.dtype;
    m.merge = request_.merge->record();
    m.merge["lambda"] = v.lambda;
    m.interface = std::move(interface);
    m.base_files = inputs.base;
    m.experts = inputs.experts;
    m.digests_from_cache = inputs.from_cache;
    m.modules = report_.modules;
    m.out_rank = options_.out_rank;  // verify --recompute needs it
    if (request_.recipe_point) {
      const fs::path destination = fs::absolute(v.relative.empty() ? fs::path(options_.out_dir) : fs::path(options_.out_dir) / v.relative);
      m.recipe = request_.recipe_point(destination.lexically_normal().string(), v.lambda);
    }
    // The model card is made from the manifest's other fields and is one of its outputs.
    text(path_in(stage, v, std::string(detail::kModelCardName)), detail::model_card(m, request_.base_model));
    std::vector<std::string> outputs = regular_files_below(v.folder.string());
    outputs.erase(std::remove(outputs.begin(), outputs.end(), std::string(kManifestName)), outputs.end());
    m.outputs = hash_files(pool_, v.folder.string(), outputs, digests_);

    write_text_file(path_in(stage, v, std::string(kManifestName)), m.to_json().dump(2) + "\n");
    return out;
  }

  const CompileRequest& request_;
  const CompileOptions& options_;
  const ProgressCallback& progress_;
  detail::ModulesByTensor by_tensor_;
  std::vector<Variant> variants_;
  // Set for a concatenation merge, whose adapters are written straight from the experts' files.
  const std::optional<std::vector<double>> concatenation_ = request_.merge->concatenation_coefficients();
  std::size_t window_ = 1;
  mutable detail::MemoryBudget budget_{options_.memory_budget};
  std::size_t done_modules_ = 0;
  std::optional<std::vector<FrozenDigest>> base_frozen_digests_;
  std::optional<HashCache> hash_cache_;  // of the inputs' digests, when asked for
  std::vector<FrozenFileChoice> frozen_files_;
  std::vector<std::string> base_files_;  // the base folder's files, relative names
  std::unordered_map<std::string, std::string> digests_;  // absolute path -> sha256
  std::vector<std::pair<std::string, std::string>> copies_;  // (source, destination) copied verbatim
  CompileReport report_;
  std::optional<detail::ThreadPool> writer_pool_;  // a sweep's writers (for_each_variant)
  detail::ThreadPool pool_;  // last: see the constructor
};

}  // namespace

bool CompileOptions::is_valid(bool have_base, std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  if (out_dir.empty()) return fail("--out = \"\", violated constraint: an output folder is required");
  if (format == OutputFormat::kCheckpoint && !have_base)
    return fail("--base = (none), violated constraint: checkpoint output needs --base (or use --format adapter)");
  if (threads > limits::max_worker_threads())
    return fail("--threads = " + std::to_string(threads) + ", violated constraint: at most " + std::to_string(limits::max_worker_threads()) +
                " (" + std::to_string(limits::kMaxThreadsPerCore) + " per core)");
  if (out_rank && *out_rank < 1) return fail("--out-rank = " + std::to_string(*out_rank) + ", violated constraint: out-rank >= 1");
  if (out_rank && format != OutputFormat::kAdapter)
    return fail("--out-rank is set, violated constraint: --out-rank applies to --format adapter only");
  if (format == OutputFormat::kAdapter && dtype != OutputDtype::kBase && dtype != OutputDtype::kF32)
    return fail(std::string("--dtype = ") + output_dtype_name(dtype) + ", violated constraint: adapters are written in f32");
  return true;
}

unsigned CompileOptions::resolved_threads() const {
  return threads ? threads : std::max(1u, std::thread::hardware_concurrency());
}

Json CompileReport::to_json() const {
  Json outputs_json = Json::array();
  for (const auto& o : outputs) {
    const Json manifest = o.manifest.to_json();
    outputs_json.push_back({{"lambda", o.lambda}, {"out_dir", o.out_dir}, {"files", manifest.at("outputs")}, {"interface", manifest.at("interface")}});
  }
  Json modules_json = Json::array();
  for (const auto& m : modules) {
    Json entry = {{"module", m.module}, {"rank", m.rank}};
    if (m.dropped_energy_fraction != 0) entry["dropped_energy_fraction"] = m.dropped_energy_fraction;
    if (!m.diagnostics.empty()) entry["diagnostics"] = m.diagnostics;
    modules_json.push_back(entry);
  }
  return {{"out_dir", out_dir},
          {"format", output_format_name(format)},
          {"merged_tensors", merged_tensors},
          {"copied_tensors", copied_tensors},
          {"copied_shards", copied_shards},
          {"outputs", outputs_json},
          {"modules", modules_json}};
}

CompileReport compile(const CompileRequest& request, const CompileOptions& options, const ProgressCallback& progress) {
  PWM_ASSERT(request.bank && request.merge);
  detail::use_single_threaded_blas();
  if (request.lambdas.empty()) throw_error(ErrorCategory::kUsage, "", "lambda is an empty list");
  for (std::size_t i = 0; i < request.lambdas.size(); ++i)
    for (std::size_t j = 0; j < i; ++j)
      if (lambda_folder_name(request.lambdas[i]) == lambda_folder_name(request.lambdas[j]))
        throw_error(ErrorCategory::kUsage, "", "lambda value " + lambda_folder_name(request.lambdas[i]).substr(7) + " is listed twice");
  std::string error;
  if (!options.is_valid(request.base != nullptr, &error)) throw_error(ErrorCategory::kUsage, "", error);
  return Compilation(request, options, progress).run();
}

}  // namespace pwmerge
