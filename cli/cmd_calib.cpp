// pwmerge calib reduce — streams raw SSR calibration inputs into a statistics file.
#include "common.h"

#include <pwmerge/formats/limits.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/bank.h>
#include <pwmerge/ssr.h>

#include <cstdio>
#include <filesystem>

namespace pwmerge::cli {
namespace {

struct ReduceArgs {
  std::vector<std::string> experts;
  std::string experts_dir;
  std::vector<std::string> raw;
  std::string out;
  unsigned threads = 0;
  bool force = false;
  bool json = false;
};

int run_reduce(const ReduceArgs& args) {
  Stopwatch clock;
  std::error_code ec;
  if (!args.force && std::filesystem::exists(std::filesystem::symlink_status(args.out, ec)))
    throw UsageError("--out " + args.out + " exists; pass --force to replace it");
  std::vector<PeftAdapter> adapters;
  const auto experts = expert_folders(args.experts, args.experts_dir);
  std::vector<std::string> inputs = args.raw;
  for (const auto& f : experts) {
    adapters.push_back(f.open());
    inputs.push_back(f.folder);
  }
  require_output_outside_inputs(args.out, inputs);
  const ExpertBank bank = ExpertBank::build(std::move(adapters), nullptr);
  SsrStatistics stats;
  {
    ProgressBar bar("modules");
    stats = reduce_calibration(bank, args.raw, args.threads, [&bar](std::size_t done, std::size_t total) {
      throw_if_interrupted();
      bar.update(done, total);
    });
  }
  write_ssr_statistics(stats, args.out, args.force);
  std::uint64_t tokens = 0;
  Json modules = Json::object();
  for (const auto& [name, s] : stats.modules) {
    tokens += s.tokens;
    modules[name] = {{"rank", s.g.rows()}, {"tokens", s.tokens}};
  }
  std::vector<std::string> without;
  for (const auto& m : bank.modules())
    if (m.entries.size() >= 2 && !stats.modules.count(m.module)) without.push_back(m.module);
  if (!without.empty())
    log_line(std::to_string(without.size()) + " modules adapted by several experts have no calibration inputs; SSR will use R = I (task arithmetic) there");
  const ResourceUse use = clock.use();
  if (args.json) {
    Json out = {{"command", "calib reduce"}, {"experts", stats.experts},     {"raw", args.raw},
                {"out", args.out},           {"modules", modules},         {"modules_without_tokens", without},
                {"resources", use.to_json()}};
    std::printf("%s\n", out.dump(2).c_str());
  } else {
    std::printf("wrote %s: statistics of %zu modules (%llu tokens in all) from %zu raw files in %.2f s\n", args.out.c_str(),
                stats.modules.size(), static_cast<unsigned long long>(tokens), args.raw.size(), use.wall_s);
  }
  return kExitOk;
}

}  // namespace

Command add_calib(CLI::App& app) {
  auto* cmd = app.add_subcommand("calib", "SSR-Merge calibration data: reduce raw layer inputs to statistics");
  cmd->require_subcommand(1);
  auto* reduce = cmd->add_subcommand("reduce", "Stream raw calibration inputs (calib.<module>.<expert>) into SSR statistics bound to the bank");
  auto args = std::make_shared<ReduceArgs>();
  reduce->add_option("--expert", args->experts, "Expert adapter folder (repeat for each expert, in merge order)");
  reduce->add_option("--experts-dir", args->experts_dir, "Folder whose subfolders (name order) are the experts");
  reduce->add_option("--raw", args->raw, "Raw calibration file (repeat; rows of the same module and expert add up)")->required();
  reduce->add_option("--out", args->out, "Statistics file to write (must not exist unless --force)")->required();
  reduce->add_option("--threads", args->threads, "Worker threads (0 = all cores); the output is the same for any value")
      ->check(CLI::Range(0u, limits::max_worker_threads()))->capture_default_str();
  reduce->add_flag("--force", args->force, "Replace an existing statistics file");
  reduce->add_flag("--json", args->json, "Print a JSON summary on stdout");
  return {cmd, [args] { return run_reduce(*args); }};
}

}  // namespace pwmerge::cli
