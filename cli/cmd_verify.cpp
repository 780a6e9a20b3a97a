// pwmerge verify — re-checks a merged output against its manifest and its base.
#include "commands.h"
#include "common.h"
#include "merge_io.h"

#include <pwmerge/formats/hf_cache.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/ssr.h>
#include <pwmerge/static_merge.h>
#include <pwmerge/verify.h>

#include <cstdio>
#include <filesystem>

namespace pwmerge::cli {
namespace {

// --recompute: the recorded merge run again on the experts given (and --calib for ssr), every
// output byte compared. Findings go into `report`; inputs that cannot be opened are errors.
void recompute(const BankArgs& bank_args, const std::string& calib, const std::string& merged, VerifyReport* report) {
  const std::string manifest_path = (std::filesystem::path(merged) / kManifestName).string();
  const Manifest manifest = read_manifest(merged);
  const InputJson record = InputJson(manifest.merge);
  const std::string method = json_string(record.contains("method") ? record.at("method") : InputJson(), manifest_path, "merge.method");
  if (method == "context-guided")
    throw UsageError("--recompute re-runs static merges; a context-guided output is re-made with pwmerge route");
  const MergeOptions options = merge_options_from_record(record, manifest_path);
  if (options.method == MergeMethod::kSSR && calib.empty()) throw UsageError("--recompute of an ssr merge needs its calibration file: --calib FILE");
  BankArgs args = bank_args;
  args.allow_interface_changes = !manifest.interface.checks_enforced;
  BankInputs in = open_bank_inputs(args);
  const ExpertBank& bank = *in.bank;
  std::vector<std::string> names;
  for (const auto& e : bank.experts()) names.push_back(e.name());
  if (InputJson(names) != record.at("experts")) {
    report->problems.push_back("the experts given (" + InputJson(names).dump() + ") are not the recorded ones (" + record.at("experts").dump() + ")");
    return;
  }
  CompileRequest request = in.request();
  SsrStatistics stats;
  std::unique_ptr<Merge> merge;
  if (options.method == MergeMethod::kSSR) {
    const InputJson& recorded = record.at("calibration");
    if (sha256_file(calib) != recorded.at("sha256")) {
      report->problems.push_back("--calib " + calib + " is not the recorded calibration file (sha256 " + recorded.at("sha256").get<std::string>() + ")");
      return;
    }
    stats = load_calibration(bank, calib, 0);
    merge = make_ssr_merge(bank, stats, options, Json(recorded));
    request.other_inputs.push_back(calib);
  } else {
    merge = make_static_merge(bank, options, in.base_ptr());
  }
  request.merge = merge.get();
  log_line("recomputing the " + method + " merge of " + std::to_string(bank.size()) + " experts to compare with " + merged);
  recompute_output(request, merged, manifest, report);
}

}  // namespace

Json verify_command(const VerifyArgs& args) {
  if (!args.recompute && (!args.bank.experts.empty() || !args.bank.experts_dir.empty() || !args.calib.empty()))
    throw UsageError("--expert, --experts-dir and --calib apply to --recompute only");
  if (args.recompute && args.bank.experts.empty() && args.bank.experts_dir.empty())
    throw UsageError("--recompute needs the experts: --expert DIR (repeat) or --experts-dir DIR");
  VerifyReport report = verify_output(resolve_model_path(args.base), args.merged, args.interface);
  if (args.recompute && report.ok()) {
    BankArgs bank = args.bank;
    bank.base = args.base;
    bank.interface = args.interface;
    recompute(bank, args.calib, args.merged, &report);
  }
  return {{"ok", report.ok()}, {"recomputed", args.recompute}, {"problems", report.problems}, {"files_checked", report.files_checked},
          {"frozen_tensors_checked", report.frozen_tensors_checked}, {"frozen_files_checked", report.frozen_files_checked}};
}

Command add_verify(CLI::App& app) {
  auto* cmd = app.add_subcommand("verify", "Re-check a merged output: manifest hashes and the frozen interface against the base");
  auto args = std::make_shared<VerifyArgs>();
  auto json = std::make_shared<bool>(false);
  cmd->add_option("--base", args->base, "The base checkpoint the output was merged from (a folder or a Hub id in the local Hugging Face cache)")->required();
  cmd->add_option("MERGED_DIR", args->merged, "Output folder written by pwmerge")->required();
  cmd->add_option("--interface", args->interface,
                  "Frozen action interface to check: auto (derived from the base, as static does), none, gr00t-n1.5 or a profile JSON file")
      ->capture_default_str();
  cmd->add_flag("--json", *json, "Print JSON on stdout");
  cmd->add_flag("--recompute", args->recompute,
                "Also re-run the merge the manifest records on the experts given (--expert / --experts-dir, --calib for ssr) and "
                "compare every output byte");
  cmd->add_option("--expert", args->bank.experts, "--recompute: an expert, NAME=DIR or DIR (repeat, in the recorded order)");
  cmd->add_option("--experts-dir", args->bank.experts_dir, "--recompute: folder whose subfolders (name order) are the experts");
  cmd->add_option("--calib", args->calib, "--recompute of an ssr merge: the calibration file it was made with");
  return {cmd, [=] {
            const Json out = verify_command(*args);
            const bool ok = out["ok"].get<bool>();
            if (*json) {
              std::printf("%s\n", out.dump(2).c_str());
            } else if (ok) {
              const auto count = [&](const char* key) { return out[key].get<std::size_t>(); };
              const auto plural = [](std::size_t n) { return n == 1 ? "" : "s"; };
              std::printf("verified %s: %zu files match the manifest, %zu frozen tensor%s identical to the base, %zu frozen file%s as recorded%s\n",
                          args->merged.c_str(), count("files_checked"), count("frozen_tensors_checked"), plural(count("frozen_tensors_checked")),
                          count("frozen_files_checked"), plural(count("frozen_files_checked")),
                          args->recompute ? "; the recorded merge, recomputed, gives the same bytes" : "");
            } else {
              for (const auto& p : out["problems"]) std::fprintf(stderr, "pwmerge: verify: %s\n", p.get<std::string>().c_str());
            }
            return ok ? kExitOk : kExitVerifyFailed;
          }};
}

}  // namespace pwmerge::cli
