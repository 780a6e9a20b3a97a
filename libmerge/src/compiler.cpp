#include <pwmerge/compiler.h>

#include <pwmerge/error.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/safetensors_writer.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/version.h>

#include "thread_pool.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>
#include <unordered_map>

namespace pwmerge {
namespace fs = std::filesystem;
namespace {

using RowMajorF = Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RowMajorD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

// Every regular file below `folder` (symlinks followed), as sorted relative paths.
std::vector<std::string> files_below(const std::string& folder) {
  std::vector<std::string> out;
  for (const auto& entry : fs::recursive_directory_iterator(folder, fs::directory_options::follow_directory_symlink))
    if (entry.is_regular_file()) out.push_back(fs::relative(entry.path(), folder).generic_string());
  std::sort(out.begin(), out.end());
  return out;
}

Json hash_files(detail::ThreadPool& pool, const std::string& folder, const std::vector<std::string>& relative,
                std::vector<OutputFileRecord>* records = nullptr) {
  std::vector<std::future<std::string>> digests;
  for (const auto& rel : relative)
    digests.push_back(pool.submit([path = (fs::path(folder) / rel).string()] { return sha256_file(path); }));
  Json list = Json::array();
  for (std::size_t i = 0; i < relative.size(); ++i) {
    const std::string digest = digests[i].get();
    const auto bytes = fs::file_size(fs::path(folder) / relative[i]);
    list.push_back({{"path", relative[i]}, {"bytes", bytes}, {"sha256", digest}});
    if (records) records->push_back({relative[i], bytes, digest});
  }
  return list;
}

Dtype resolve_dtype(OutputDtype requested, Dtype base) {
  switch (requested) {
    case OutputDtype::kBase: return base;
    case OutputDtype::kF32: return Dtype::kF32;
    case OutputDtype::kBF16: return Dtype::kBF16;
    case OutputDtype::kF16: return Dtype::kF16;
  }
  return base;
}

// W0 + dW for one module, encoded in `out_dtype`.
std::vector<std::byte> fold_module(const Checkpoint& base, const BankModule& module, const LowRankUpdate& update,
                                   Dtype out_dtype) {
  const TensorLocation& where = base.at(module.base_tensor);
  const TensorInfo& t = *where.tensor;
  const auto m = static_cast<Eigen::Index>(module.rows), n = static_cast<Eigen::Index>(module.cols);
  PWM_ASSERT(update.b.rows() == m && update.a.cols() == n);
  std::vector<float> w(static_cast<std::size_t>(t.numel()));
  decode_to_float(t.dtype, base.data(where), w);
  base.release(where);
  Eigen::Map<RowMajorF> weights(w.data(), m, n);
  const Eigen::MatrixXf b = update.b.cast<float>();
  const RowMajorF a = update.a.cast<float>();
  weights.noalias() += b * a;
  if (!weights.allFinite())
    throw Error(ErrorCategory::kNumeric, base.folder(), module.base_tensor, Error::kNoOffset,
                "merged weight is not finite (the update overflows float)");
  std::vector<std::byte> out(w.size() * (dtype_bits(out_dtype) / 8));
  encode_from_float(out_dtype, w, out);
  return out;
}

std::vector<std::byte> encode_f32(const RowMajorD& m) {
  const RowMajorF f = m.cast<float>();
  std::vector<std::byte> out(static_cast<std::size_t>(f.size()) * 4);
  std::memcpy(out.data(), f.data(), out.size());
  return out;
}

struct AdapterFactors {
  std::vector<std::byte> lora_a, lora_b;
  ModuleReport report;
};

// In PEFT's convention (Linear: lora_B [out, k] @ lora_A [k, in]; fan_in_fan_out transposed).
AdapterFactors adapter_factors(const BankModule& module, const LowRankUpdate& merged, const CompileOptions& options) {
  TruncationReport truncation;
  const LowRankUpdate update = options.out_rank ? truncate_update(merged, *options.out_rank, &truncation) : merged;
  AdapterFactors f;
  f.report = {module.module, update.rank(), truncation.dropped_energy_fraction};
  if (module.fan_in_fan_out) {
    f.lora_a = encode_f32(update.b.transpose());
    f.lora_b = encode_f32(update.a.transpose());
  } else {
    f.lora_a = encode_f32(update.a);
    f.lora_b = encode_f32(update.b);
  }
  return f;
}

// Rank of a module's merged update as compile() will write it (shapes must be known up front).
std::int64_t planned_rank(const BankModule& module, const CompileOptions& options) {
  const auto total = static_cast<std::int64_t>(module.total_rank());
  const std::int64_t core = std::min({total, static_cast<std::int64_t>(module.rows), static_cast<std::int64_t>(module.cols)});
  return options.out_rank ? std::min(core, *options.out_rank) : core;
}

class Compilation {
 public:
  Compilation(const CompileRequest& request, const CompileOptions& options, const ProgressCallback& progress)
      : request_(request), options_(options), progress_(progress), pool_(options.resolved_threads()) {
    for (const auto& m : request.bank->modules()) total_modules_ += 1, by_tensor_.emplace(m.base_tensor, &m);
  }

  CompileReport run() {
    StagedDirectory stage(options_.out_dir, options_.force);
    report_.out_dir = options_.out_dir;
    report_.format = options_.format;
    if (options_.format == OutputFormat::kCheckpoint) write_checkpoint(stage);
    else write_adapter(stage);
    copy_frozen_files_for_adapter(stage);
    const Json interface = prove_interface(stage);
    write_manifest(stage, interface);
    stage.commit();
    return std::move(report_);
  }

 private:
  void tick() {
    ++done_modules_;
    if (progress_) progress_(done_modules_, total_modules_);
  }

  void write_checkpoint(StagedDirectory& stage) {
    const Checkpoint& base = *request_.base;
    std::uint64_t total_data = 0;
    bool sizes_changed = false;
    std::vector<std::pair<std::string, std::string>> weight_map;
    for (std::size_t s = 0; s < base.shards().size(); ++s) {
      const SafetensorsFile& shard = base.shards()[s];
      const std::string& shard_name = base.shard_names()[s];
      const std::string out_path = stage.path_for(shard_name);
      std::vector<const BankModule*> merged(shard.tensors().size(), nullptr);
      std::vector<TensorPlan> plans;
      for (std::size_t i = 0; i < shard.tensors().size(); ++i) {
        const TensorInfo& t = shard.tensors()[i];
        weight_map.emplace_back(t.name, shard_name);
        const auto it = by_tensor_.find(t.name);
        Dtype dtype = t.dtype;
        if (it != by_tensor_.end()) {
          merged[i] = it->second;
          dtype = resolve_dtype(options_.dtype, t.dtype);
        }
        plans.push_back({t.name, dtype, t.shape});
        total_data += plans.back().byte_size();
        sizes_changed = sizes_changed || dtype != t.dtype;
      }
      if (std::none_of(merged.begin(), merged.end(), [](const BankModule* m) { return m != nullptr; })) {
        copy_file_verbatim(shard.path(), out_path);
        report_.copied_shards += 1;
        report_.copied_tensors += shard.tensors().size();
        continue;
      }
      std::map<std::string, std::string> metadata = shard.metadata();
      metadata["format"] = "pt";
      SafetensorsWriter writer(out_path, plans, metadata);
      // Keep a bounded window of merged tensors in flight ahead of the writer.
      const std::size_t window = 2 * static_cast<std::size_t>(pool_.size());
      std::vector<std::future<std::vector<std::byte>>> futures(plans.size());
      std::size_t next = 0, in_flight = 0;
      for (std::size_t i = 0; i < plans.size(); ++i) {
        for (; next < plans.size() && in_flight < window; ++next) {
          if (!merged[next]) continue;
          const BankModule* module = merged[next];
          const Dtype dtype = plans[next].dtype;
          futures[next] = pool_.submit([this, module, dtype] {
            return fold_module(*request_.base, *module, request_.update(*module), dtype);
          });
          ++in_flight;
        }
        const TensorInfo& t = shard.tensors()[i];
        if (merged[i]) {
          const std::vector<std::byte> bytes = futures[i].get();
          --in_flight;
          writer.write_tensor(t.name, bytes);
          report_.merged_tensors += 1;
          report_.modules.push_back({merged[i]->module, planned_rank(*merged[i], options_), 0.0});
          tick();
        } else {
          writer.write_tensor(t.name, shard.data(t));
          shard.release(t);
          report_.copied_tensors += 1;
        }
      }
      writer.finish();
    }
    if (base.sharded()) {
      const std::string index_source = (fs::path(base.folder()) / kIndexFileName).string();
      const std::string index_out = stage.path_for(std::string(kIndexFileName));
      if (!sizes_changed) {
        copy_file_verbatim(index_source, index_out);
      } else {
        // Keep the base's index (unknown keys included) and correct total_size.
        Json index = read_json_file(index_source);
        index["metadata"]["total_size"] = total_data;
        write_text_file(index_out, index.dump(2) + "\n");
      }
    }
    copy_non_tensor_files(stage);
  }

  void copy_non_tensor_files(StagedDirectory& stage) {
    const Checkpoint& base = *request_.base;
    std::set<std::string> handled(base.shard_names().begin(), base.shard_names().end());
    handled.emplace(kIndexFileName);
    handled.emplace(kManifestName);
    for (const auto& rel : files_below(base.folder()))
      if (!handled.count(rel)) copy_file_verbatim((fs::path(base.folder()) / rel).string(), stage.path_for(rel));
  }

  void write_adapter(StagedDirectory& stage) {
    const auto& modules = request_.bank->modules();
    if (modules.empty()) throw_error(ErrorCategory::kUsage, "", "the experts adapt no module; there is nothing to merge");
    const bool fifo = modules.front().fan_in_fan_out;
    for (const auto& m : modules)
      if (m.fan_in_fan_out != fifo)
        throw_error(ErrorCategory::kUnsupported, m.module,
                    "mixes fan_in_fan_out and regular modules; one PEFT adapter cannot hold both");
    std::vector<TensorPlan> plans;
    std::unordered_map<std::string, std::pair<std::size_t, bool>> tensor_to_module;  // -> (module, is_A)
    std::map<std::int64_t, std::size_t> rank_votes;
    for (std::size_t i = 0; i < modules.size(); ++i) {
      const BankModule& m = modules[i];
      const auto k = static_cast<std::uint64_t>(planned_rank(m, options_));
      const std::uint64_t out = fifo ? m.cols : m.rows, in = fifo ? m.rows : m.cols;
      const std::string prefix = std::string(kPeftKeyPrefix) + m.module;
      plans.push_back({prefix + ".lora_A.weight", Dtype::kF32, {k, in}});
      plans.push_back({prefix + ".lora_B.weight", Dtype::kF32, {out, k}});
      tensor_to_module[plans[plans.size() - 2].name] = {i, true};
      tensor_to_module[plans.back().name] = {i, false};
      rank_votes[static_cast<std::int64_t>(k)] += 1;
    }
    plans = reference_order(std::move(plans));
    SafetensorsWriter writer(stage.path_for(std::string(kAdapterWeightsName)), plans);
    std::vector<std::shared_future<AdapterFactors>> futures(modules.size());
    std::vector<int> remaining(modules.size(), 2);
    // Modules in the order the writer first needs them; the pool works a window ahead.
    std::vector<std::size_t> order, position(modules.size(), modules.size());
    for (const auto& p : plans) {
      const std::size_t mi = tensor_to_module.at(p.name).first;
      if (position[mi] == modules.size()) {
        position[mi] = order.size();
        order.push_back(mi);
      }
    }
    const std::size_t window = 2 * static_cast<std::size_t>(pool_.size());
    std::size_t submitted = 0;
    for (const auto& p : plans) {
      const auto [mi, is_a] = tensor_to_module.at(p.name);
      for (; submitted < order.size() && submitted <= position[mi] + window; ++submitted) {
        const BankModule* module = &modules[order[submitted]];
        futures[order[submitted]] = pool_.submit([this, module] {
          return adapter_factors(*module, request_.update(*module), options_);
        }).share();
      }
      const AdapterFactors& f = futures[mi].get();
      writer.write_tensor(p.name, is_a ? f.lora_a : f.lora_b);
      if (--remaining[mi] == 0) {
        report_.modules.push_back(f.report);
        report_.merged_tensors += 1;
        futures[mi] = {};
        tick();
      }
    }
    writer.finish();
    std::sort(report_.modules.begin(), report_.modules.end(),
              [](const ModuleReport& a, const ModuleReport& b) { return a.module < b.module; });

    // Scale 1 everywhere: lora_alpha = r, and alpha_pattern = rank_pattern where ranks differ.
    const std::int64_t r = std::max_element(rank_votes.begin(), rank_votes.end(), [](const auto& a, const auto& b) {
                             return a.second < b.second;
                           })->first;
    Json rank_pattern = Json::object(), alpha_pattern = Json::object(), targets = Json::array();
    for (const auto& m : report_.modules) {
      targets.push_back(m.module);
      if (m.rank != r) {
        std::string escaped;
        for (char c : m.module) escaped += (c == '.' ? std::string("\\.") : std::string(1, c));
        rank_pattern[escaped] = m.rank;
        alpha_pattern[escaped] = m.rank;
      }
    }
    const AdapterConfig& first = request_.bank->experts().front().config();
    Json config = {
        {"alpha_pattern", alpha_pattern}, {"base_model_name_or_path", first.base_model_name_or_path},
        {"bias", "none"}, {"fan_in_fan_out", fifo}, {"inference_mode", true}, {"init_lora_weights", true},
        {"layers_pattern", nullptr}, {"layers_to_transform", nullptr}, {"lora_alpha", r}, {"lora_bias", false},
        {"lora_dropout", 0.0}, {"modules_to_save", nullptr}, {"peft_type", "LORA"}, {"r", r},
        {"rank_pattern", rank_pattern}, {"target_modules", targets},
        {"task_type", first.task_type.empty() ? Json(nullptr) : Json(first.task_type)}, {"use_dora", false},
        {"use_rslora", false}};
    write_text_file(stage.path_for(std::string(kAdapterConfigName)), config.dump(2) + "\n");
  }

  // Frozen files travel with an adapter too, so the runtime loads the same normalization.
  void copy_frozen_files_for_adapter(StagedDirectory& stage) {
    if (options_.format != OutputFormat::kAdapter) return;
    for (const auto& file : request_.profile.frozen_files) {
      std::vector<std::string> sources;
      if (request_.base) sources.push_back(request_.base->folder());
      for (const auto& e : request_.bank->experts()) sources.push_back(e.folder());
      for (const auto& folder : sources) {
        const fs::path p = fs::path(folder) / file;
        std::error_code ec;
        if (fs::exists(p, ec)) {
          copy_file_verbatim(p.string(), stage.path_for(file));
          break;
        }
      }
    }
  }

  Json prove_interface(StagedDirectory& stage) {
    const InterfaceProfile& profile = request_.profile;
    Json proof = {{"profile", profile.to_json()}, {"checks", request_.interface_checks_disabled ? "disabled" : "enforced"}};
    if (profile.empty()) {
      proof["verified"] = true;
      return proof;
    }
    std::vector<std::string> problems;
    Json tensors = Json::array(), files = Json::array();
    if (request_.base) {
      const auto digests = frozen_tensor_digests(profile, *request_.base);
      for (const auto& d : digests) tensors.push_back(d.to_json());
      if (options_.format == OutputFormat::kCheckpoint) {
        const Checkpoint out = Checkpoint::open(stage.staging());
        for (const auto& d : digests) {
          const TensorLocation& b = request_.base->at(d.name);
          const TensorLocation* o = out.find(d.name);
          const auto bb = request_.base->data(b);
          if (!o || o->tensor->dtype != b.tensor->dtype || o->tensor->shape != b.tensor->shape ||
              !std::equal(bb.begin(), bb.end(), out.data(*o).begin(), out.data(*o).end()))
            problems.push_back("frozen tensor " + d.name + " differs from the base");
          request_.base->release(b);
          if (o) out.release(*o);
        }
      }
      for (const auto& d : frozen_file_digests(profile, request_.base->folder())) {
        files.push_back(d.to_json());
        const fs::path staged = fs::path(stage.staging()) / d.name;
        std::error_code ec;
        if (!fs::exists(staged, ec) || sha256_file(staged.string()) != d.sha256)
          problems.push_back("frozen file " + d.name + " differs from the base");
      }
    } else {
      // Adapter merged without a base: the proof is that no LoRA touches a frozen tensor.
      for (const auto& m : request_.bank->modules())
        if (profile.is_frozen_tensor(m.base_tensor)) problems.push_back("LoRA on frozen tensor " + m.base_tensor);
      for (const auto& d : frozen_file_digests(profile, stage.staging())) files.push_back(d.to_json());
    }
    if (!problems.empty() && !request_.interface_checks_disabled)
      throw_error(ErrorCategory::kInterface, options_.out_dir, "output would change the frozen action interface: " + problems.front());
    proof["frozen_tensors"] = tensors;
    proof["frozen_files"] = files;
    proof["verified"] = problems.empty();
    if (!problems.empty()) proof["problems"] = problems;
    return proof;
  }

  void write_manifest(StagedDirectory& stage, const Json& interface) {
    Json inputs = Json::object();
    if (request_.base) inputs["base"] = {{"files", hash_files(pool_, request_.base->folder(), files_below(request_.base->folder()))}};
    Json experts = Json::array();
    for (const auto& e : request_.bank->experts())
      experts.push_back({{"name", e.name()}, {"files", hash_files(pool_, e.folder(), files_below(e.folder()))}});
    inputs["experts"] = experts;
    std::vector<std::string> outputs = files_below(stage.staging());
    outputs.erase(std::remove(outputs.begin(), outputs.end(), std::string(kManifestName)), outputs.end());
    const Json output_files = hash_files(pool_, stage.staging(), outputs, &report_.files);

    Json modules = Json::array();
    for (const auto& m : report_.modules) {
      Json entry = {{"module", m.module}, {"rank", m.rank}};
      if (options_.out_rank) entry["dropped_energy_fraction"] = m.dropped_energy_fraction;
      modules.push_back(entry);
    }
    report_.manifest = {
        {"tool", {{"name", "pwmerge"}, {"version", kVersion}, {"commit", kGitCommit}}},
        {"format", options_.format == OutputFormat::kCheckpoint ? "checkpoint" : "adapter"},
        {"dtype", output_dtype_name(options_.dtype)},
        {"merge", request_.merge_record},
        {"interface", interface},
        {"inputs", inputs},
        {"outputs", output_files},
        {"modules", modules}};
    if (options_.out_rank) report_.manifest["out_rank"] = *options_.out_rank;
    write_text_file(stage.path_for(std::string(kManifestName)), report_.manifest.dump(2) + "\n");
  }

  const CompileRequest& request_;
  const CompileOptions& options_;
  const ProgressCallback& progress_;
  detail::ThreadPool pool_;
  std::unordered_map<std::string, const BankModule*> by_tensor_;
  std::size_t total_modules_ = 0, done_modules_ = 0;
  CompileReport report_;
};

}  // namespace

std::optional<OutputDtype> parse_output_dtype(const std::string& name) {
  if (name == "base") return OutputDtype::kBase;
  if (name == "f32") return OutputDtype::kF32;
  if (name == "bf16") return OutputDtype::kBF16;
  if (name == "f16") return OutputDtype::kF16;
  return std::nullopt;
}

const char* output_dtype_name(OutputDtype dtype) {
  switch (dtype) {
    case OutputDtype::kBase: return "base";
    case OutputDtype::kF32: return "f32";
    case OutputDtype::kBF16: return "bf16";
    case OutputDtype::kF16: return "f16";
  }
  return "?";
}

bool CompileOptions::is_valid(bool have_base, std::string* error) const {
  auto fail = [&](const std::string& text) {
    if (error) *error = text;
    return false;
  };
  if (out_dir.empty()) return fail("out = \"\", violated constraint: an output folder is required");
  if (format == OutputFormat::kCheckpoint && !have_base)
    return fail("base = (none), violated constraint: checkpoint output needs --base (or use --format adapter)");
  if (out_rank && *out_rank < 1) return fail("out-rank = " + std::to_string(*out_rank) + ", violated constraint: out-rank >= 1");
  if (out_rank && format != OutputFormat::kAdapter)
    return fail("out-rank is set, violated constraint: --out-rank applies to --format adapter only");
  if (format == OutputFormat::kAdapter && dtype != OutputDtype::kBase && dtype != OutputDtype::kF32)
    return fail(std::string("dtype = ") + output_dtype_name(dtype) + ", violated constraint: adapters are written in f32");
  return true;
}

unsigned CompileOptions::resolved_threads() const {
  return threads ? threads : std::max(1u, std::thread::hardware_concurrency());
}

Json CompileReport::to_json() const {
  Json files_json = Json::array();
  for (const auto& f : files) files_json.push_back({{"path", f.path}, {"bytes", f.bytes}, {"sha256", f.sha256}});
  return {{"out_dir", out_dir},
          {"format", format == OutputFormat::kCheckpoint ? "checkpoint" : "adapter"},
          {"merged_tensors", merged_tensors},
          {"copied_tensors", copied_tensors},
          {"copied_shards", copied_shards},
          {"files", files_json},
          {"interface", manifest.value("interface", Json::object())}};
}

CompileReport compile(const CompileRequest& request, const CompileOptions& options, const ProgressCallback& progress) {
  PWM_ASSERT(request.bank && request.update);
  std::string error;
  if (!options.is_valid(request.base != nullptr, &error)) throw_error(ErrorCategory::kUsage, "", error);
  return Compilation(request, options, progress).run();
}

}  // namespace pwmerge
