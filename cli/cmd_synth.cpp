// pwmerge synth — writes a synthetic GR00T-N1.5-shaped base and expert bank.
#include "common.h"

#include <pwmerge/synth.h>

#include <cstdio>

namespace pwmerge::cli {

Command add_synth(CLI::App& app) {
  auto* cmd = app.add_subcommand("synth", "Write a synthetic GR00T-N1.5-shaped base checkpoint and a bank of LoRA experts");
  auto options = std::make_shared<SynthOptions>();
  auto layout = std::make_shared<std::string>("all-linear");
  auto dtype = std::make_shared<std::string>("bf16");
  auto interface = std::make_shared<std::string>("shared");
  auto json = std::make_shared<bool>(false);
  cmd->add_option("--profile", options->profile, "Shapes: gr00t-n1.5 (real sizes) or gr00t-n1.5-tiny (widths / 16)")
      ->check(CLI::IsMember({"gr00t-n1.5", "gr00t-n1.5-tiny"}))->capture_default_str();
  cmd->add_option("--experts", options->experts, "Number of experts")->required()->check(CLI::Range(std::size_t{1}, kMaxSynthExperts));
  cmd->add_option("--rank", options->rank, "LoRA rank r")->capture_default_str();
  cmd->add_option("--alpha", options->alpha, "LoRA alpha (scale alpha/r)")->capture_default_str();
  cmd->add_option("--layout", *layout, "all-linear: 120 modules (q,k,v,out,ff); qkv: 60 modules (the public GR00T script)")
      ->check(CLI::IsMember({"all-linear", "qkv"}))->capture_default_str();
  cmd->add_option("--interface", *interface,
                  "shared: every expert post-trained under one normalization (mergeable); task-specific: the paper's ablation "
                  "bank, each expert with its own statistics and a trained action encoder/decoder (merging it is refused)")
      ->check(CLI::IsMember({"shared", "task-specific"}))->capture_default_str();
  cmd->add_option("--base-dtype", *dtype, "Base checkpoint dtype")->check(CLI::IsMember({"f32", "bf16"}))->capture_default_str();
  cmd->add_option("--seed", options->seed, "Random seed (output is deterministic for a seed)")->capture_default_str();
  cmd->add_option("--contexts", options->contexts,
                  "Also write N routing episodes drawn from the task structure to OUT/contexts.safetensors (context, mask, labels)")
      ->capture_default_str();
  cmd->add_option("--calib", options->calib_tokens,
                  "Also write OUT/calib.safetensors: this many calibration tokens per expert and adapted module (SSR-Merge; 0 = none)")
      ->capture_default_str();
  cmd->add_option("--out", options->out_dir, "Output folder (base/ and experts/ inside)")->required();
  cmd->add_flag("--force", options->force, "Replace an existing output folder");
  cmd->add_flag("--json", *json, "Print a JSON summary on stdout");
  return {cmd, [=] {
            options->layout = *layout == "qkv" ? SynthLayout::kQkv : SynthLayout::kAllLinear;
            options->base_dtype = *dtype == "f32" ? Dtype::kF32 : Dtype::kBF16;
            options->interface = *interface == "task-specific" ? SynthInterface::kTaskSpecific : SynthInterface::kShared;
            std::string error;
            if (!options->is_valid(&error)) throw UsageError(error);
            Stopwatch clock;
            const SynthReport report = synthesize(*options);
            if (*json) {
              Json out = {{"command", "synth"}, {"profile", options->profile}, {"base", report.base_dir},
                          {"experts", report.expert_dirs}, {"adapted_modules", report.adapted_modules},
                          {"base_tensor_bytes", report.base_tensor_bytes},
                          {"contexts", report.contexts_file.empty() ? Json(nullptr) : Json(report.contexts_file)},
                          {"calib", report.calib_file.empty() ? Json(nullptr) : Json(report.calib_file)},
                          {"resources", clock.use().to_json()}};
              std::printf("%s\n", out.dump(2).c_str());
            } else {
              std::printf("wrote %s (%llu tensor bytes) and %zu experts adapting %zu modules under %s\n", report.base_dir.c_str(),
                          static_cast<unsigned long long>(report.base_tensor_bytes), report.expert_dirs.size(),
                          report.adapted_modules, options->out_dir.c_str());
            }
            return kExitOk;
          }};
}

}  // namespace pwmerge::cli
