#include "merge_io.h"

#include "common.h"

#include <pwmerge/error.h>
#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/gr00t_metadata.h>
#include <pwmerge/formats/hf_cache.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/recipe.h>
#include <pwmerge/static_merge.h>

#include <filesystem>

namespace pwmerge::cli {

void add_bank_options(CLI::App* cmd, BankArgs& args, const std::string& base_help) {
  cmd->add_option("--base", args.base, base_help + " (a folder, or a Hub id org/name[@rev] found in the local Hugging Face cache)");
  cmd->add_option("--expert", args.experts,
                  "Expert: NAME=DIR or DIR, an adapter folder or a trainer's run folder (repeat for each expert; DIR may be a Hub id)");
  cmd->add_option("--experts-dir", args.experts_dir, "Folder whose subfolders (name order) are the experts; each must hold adapter_config.json");
  cmd->add_option("--interface", args.interface, "Frozen action interface: auto, none, gr00t-n1.5 or a profile JSON file")
      ->capture_default_str();
  cmd->add_flag("--allow-interface-changes", args.allow_interface_changes,
                "DANGEROUS: skip the frozen-interface checks; experts may then change normalization statistics, action "
                "encoder or decoder, the manifest records it and `pwmerge verify` fails");
}

BankInputs open_bank_inputs(const BankArgs& args, const std::function<void(std::size_t)>& validate_count) {
  const auto folders = expert_folders(args.experts, args.experts_dir);
  if (validate_count) validate_count(folders.size());
  BankInputs in;
  if (!args.experts_dir.empty()) in.listed_folders.push_back(args.experts_dir);
  const std::string base_folder = resolve_model_path(args.base);  // a folder or a Hub id
  if (!base_folder.empty()) in.base.emplace(Checkpoint::open(base_folder));
  // A Hub id names the base on the model card; a local folder its name.
  if (!base_folder.empty()) {
    std::filesystem::path folder = std::filesystem::absolute(base_folder).lexically_normal();
    if (folder.filename().empty()) folder = folder.parent_path();  // "bank/base/"
    in.base_model = base_folder != args.base ? args.base : folder.filename().string();
  }
  std::vector<PeftAdapter> adapters;
  for (const auto& f : folders) adapters.push_back(f.open());
  std::vector<const PeftAdapter*> adapter_ptrs;
  for (const auto& a : adapters) adapter_ptrs.push_back(&a);

  in.profile = resolve_profile(args.interface, base_folder.empty() ? nullptr : &base_folder, adapter_ptrs);
  in.interface_spec = args.interface;
  in.interface_checks_disabled = args.allow_interface_changes;
  std::error_code ec;
  if (in.profile.empty())
    for (const auto* a : adapter_ptrs)
      if (std::filesystem::exists(std::filesystem::path(a->folder()) / kGr00tMetadataPath, ec)) {
        log_line("WARNING: --interface " + args.interface + ": expert '" + a->name() + "' carries " + std::string(kGr00tMetadataPath) +
                 " but no interface is enforced; the output does not carry the experts' normalization (use --interface auto)");
        break;
      }
  if (args.allow_interface_changes) {
    log_line("WARNING: --allow-interface-changes: experts may change the frozen action interface (" + in.profile.name +
             "); the merged policy's normalization statistics, action encoder or decoder may then differ from the base's,");
    log_line("WARNING: and the manifest will say so. Merged policies whose action interface drifts are known to fail.");
  } else {
    check_experts(in.profile, in.base_ptr(), adapter_ptrs);
  }
  in.bank = std::make_unique<ExpertBank>(ExpertBank::build(std::move(adapters), in.base_ptr()));
  return in;
}

CompileRequest BankInputs::request() const {
  CompileRequest r;
  r.bank = bank.get();
  r.base = base_ptr();
  r.profile = profile;
  r.interface_checks_disabled = interface_checks_disabled;
  r.other_inputs = listed_folders;
  r.base_model = base_model;
  return r;
}

const SsrStatistics& CalibrationInput::statistics(const ExpertBank& bank, unsigned threads) {
  if (!stats_) {
    ProgressBar bar("calibration modules");
    stats_ = load_calibration(bank, path_, threads, &kind_, [&bar](std::size_t done, std::size_t total) {
      throw_if_interrupted();
      bar.update(done, total);
    });
    sha256_ = sha256_file(path_);
  }
  return *stats_;
}

void CalibrationInput::check(const ExpertBank& bank) {
  if (!sha256_.empty()) return;
  kind_ = CalibrationFile::open(path_, calibration_schema(bank)).kind();
  if (kind_ == CalibrationKind::kStats) statistics(bank, 1);
  sha256_ = sha256_file(path_);
}

Json CalibrationInput::record() const {
  PWM_ASSERT(!sha256_.empty());
  return {{"file", std::filesystem::path(path_).filename().string()}, {"kind", calibration_kind_name(kind_)}, {"sha256", sha256_}};
}

std::unique_ptr<Merge> make_merge(const BankInputs& in, const MergeOptions& options, CalibrationInput* calibration, unsigned threads) {
  if (options.method != MergeMethod::kSSR) return make_static_merge(*in.bank, options, in.base_ptr());
  if (!calibration) throw UsageError("--method ssr needs calibration data: --calib FILE");
  const SsrStatistics& stats = calibration->statistics(*in.bank, threads);
  return make_ssr_merge(*in.bank, stats, options, calibration->record());
}

std::function<Json(const std::string&, double)> recipe_point_of(const BankInputs& in, const MergeOptions& options, const CompileOptions& output,
                                                                const std::string& calibration, const Json& overrides) {
  namespace fs = std::filesystem;
  const auto absolute = [](const std::string& p) { return fs::absolute(p).lexically_normal().string(); };
  RecipePoint point;
  if (in.base) point.base = absolute(in.base->folder());
  for (const auto& e : in.bank->experts()) point.experts.emplace_back(e.name(), absolute(e.folder()));
  const std::string& spec = in.interface_spec;
  point.interface = is_builtin_profile_spec(spec) ? spec : absolute(spec);
  point.allow_interface_changes = in.interface_checks_disabled;
  if (!calibration.empty()) point.calibration = absolute(calibration);
  point.options = options.resolved();
  point.overrides = overrides;
  point.format = output.format;
  point.dtype = output.dtype;
  point.out_rank = output.out_rank;
  return [point](const std::string& folder, double lambda) {
    RecipePoint at = point;
    at.options.lambdas = {lambda};
    return at.to_json(folder);
  };
}

void add_output_options(CLI::App* cmd, OutputArgs& args, bool out_required) {
  auto* out = cmd->add_option("--out", args.out, "Output folder (must not exist unless --force)");
  if (out_required) out->required();
  cmd->add_option("--format", args.format, "checkpoint: W0 + lambda*dW folded; adapter: a merged PEFT adapter")
      ->check(CLI::IsMember({"checkpoint", "adapter"}))->capture_default_str();
  cmd->add_option("--dtype", args.dtype, "dtype of merged tensors: base, f32, bf16, f16 (other tensors are copied as they are)")
      ->check(CLI::IsMember({"base", "f32", "bf16", "f16"}))->capture_default_str();
  cmd->add_option("--threads", args.threads, "Worker threads (0 = all cores); the output is the same for any value")
      ->check(CLI::Range(0u, limits::max_worker_threads()))
      ->capture_default_str();
  cmd->add_option("--out-rank", args.out_rank, "Adapter output: truncate each module to this rank by SVD (reports dropped energy)");
  cmd->add_flag("--force", args.force, "Replace an existing output folder");
  cmd->add_option("--hash-cache", args.hash_cache,
                  "Folder of input digests: an input whose device, inode, size, mtime and ctime are recorded there is not read again "
                  "for its sha256 (the manifest lists those inputs; outputs are always hashed)");
}

CompileOptions compile_options_from(const OutputArgs& args, bool have_base) {
  CompileOptions options;
  options.out_dir = args.out;
  // CLI11 checks these for the command line; the Python module passes them through as given.
  if (args.format != "checkpoint" && args.format != "adapter") throw UsageError("--format " + args.format + ": expected checkpoint or adapter");
  const auto dtype = parse_output_dtype(args.dtype);
  if (!dtype) throw UsageError("--dtype " + args.dtype + ": expected base, f32, bf16 or f16");
  if (args.threads > limits::max_worker_threads())
    throw UsageError("--threads " + std::to_string(args.threads) + ": at most " + std::to_string(limits::max_worker_threads()));
  options.format = args.format == "adapter" ? OutputFormat::kAdapter : OutputFormat::kCheckpoint;
  options.dtype = *dtype;
  options.force = args.force;
  options.threads = args.threads;
  if (args.out_rank > 0) options.out_rank = args.out_rank;
  options.hash_cache = args.hash_cache;
  std::string error;
  if (!options.is_valid(have_base, &error)) throw UsageError(error);
  std::error_code ec;
  if (!args.force && std::filesystem::exists(std::filesystem::symlink_status(args.out, ec)))
    throw UsageError("--out " + args.out + " exists; pass --force to replace it");
  return options;
}

}  // namespace pwmerge::cli
