#include "router_args.h"

#include "common.h"
#include "method_options.h"

#include <pwmerge/methods.h>

#include <algorithm>
#include <utility>

namespace pwmerge::cli {

void add_router_options(CLI::App* cmd, RouterArgs& args) {
  // The context-guided merge's parameters, described in the method registry (methods.h).
  cmd->add_option("--select", args.select, parameter_help("select"))->capture_default_str();
  cmd->add_option("--layers", args.layers, parameter_help("layers"))->capture_default_str();
  cmd->add_option("--score", args.score, parameter_help("score"))
      ->check(CLI::IsMember(find_merge_parameter("score")->choices))->capture_default_str();
  cmd->add_option("--proj", args.proj, parameter_help("proj"))
      ->check(CLI::IsMember(find_merge_parameter("proj")->choices))->capture_default_str();
  cmd->add_option("--score-precision", args.score_precision, parameter_help("score_precision"))
      ->check(CLI::IsMember(find_merge_parameter("score_precision")->choices))->capture_default_str();
}

RouterOptions router_options_from(const RouterArgs& args) {
  RouterOptions options;
  const auto selection = Selection::parse(args.select);
  if (!selection) throw UsageError("--select " + args.select + ": expected adaptive, top1, top2 or top=N with N >= 1");
  options.selection = *selection;
  options.layers = args.layers;
  // CLI11 checks these for the command line against the same registry choices; the Python
  // module passes them through as given.
  const std::pair<const char*, const std::string*> choices[] = {{"score", &args.score}, {"proj", &args.proj}, {"score_precision", &args.score_precision}};
  for (const auto& [name, value] : choices) {
    const ParameterInfo* p = find_merge_parameter(name);
    if (std::find(p->choices.begin(), p->choices.end(), *value) == p->choices.end())
      throw UsageError(p->flag() + " " + *value + ": expected one of " + Json(p->choices).dump());
  }
  options.score = args.score == "raw" ? ScoreKind::kRaw : ScoreKind::kNormalized;
  options.projection = args.proj == "v" ? ScoreProjection::kValue : args.proj == "kv" ? ScoreProjection::kKeyValue : ScoreProjection::kKey;
  options.precision = args.score_precision == "bf16" ? ScorePrecision::kBf16 : ScorePrecision::kF32;
  return options;
}

std::vector<std::string> expert_names(const ExpertBank& bank) {
  std::vector<std::string> names;
  for (const auto& expert : bank.experts()) names.push_back(expert.name());  // the folder's base name
  return names;
}

}  // namespace pwmerge::cli
