#include "router_args.h"

#include "common.h"


namespace pwmerge::cli {

void add_router_options(CLI::App* cmd, RouterArgs& args) {
  cmd->add_option("--select", args.select, "Expert set: adaptive (k* from leave-one-layer-out stability), top1, top2 or top=N")
      ->capture_default_str();
  cmd->add_option("--layers", args.layers, "Scoring layers: ECMAScript regex matched against whole module names")
      ->capture_default_str();
  cmd->add_option("--score", args.score, "normalized: ||dW H||^2 / (||dW||^2 ||H||^2); raw: ||dW H||^2")
      ->check(CLI::IsMember({"normalized", "raw"}))->capture_default_str();
  cmd->add_option("--proj", args.proj, "Scored projection beside each scoring layer: k (key), v (value) or kv (both, added per layer)")
      ->check(CLI::IsMember({"k", "v", "kv"}))->capture_default_str();
}

RouterOptions router_options_from(const RouterArgs& args) {
  RouterOptions options;
  const auto selection = Selection::parse(args.select);
  if (!selection) throw UsageError("--select " + args.select + ": expected adaptive, top1, top2 or top=N with N >= 1");
  options.selection = *selection;
  options.layers = args.layers;
  options.score = args.score == "raw" ? ScoreKind::kRaw : ScoreKind::kNormalized;
  options.projection = args.proj == "v" ? ScoreProjection::kValue : args.proj == "kv" ? ScoreProjection::kKeyValue : ScoreProjection::kKey;
  return options;
}

std::vector<std::string> expert_names(const ExpertBank& bank) {
  std::vector<std::string> names;
  for (const auto& expert : bank.experts()) names.push_back(expert.name());  // the folder's base name
  return names;
}

}  // namespace pwmerge::cli
