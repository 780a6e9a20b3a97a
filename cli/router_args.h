// The router's command-line options, shared by `pwmerge route` and `pwmerge serve`, and the
// expert names both report (folder base names, input order).
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/router.h>

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

namespace pwmerge::cli {

struct RouterArgs {
  std::string select = "adaptive";
  std::string layers = kDefaultScoringLayers;
  std::string score = "normalized";
  std::string proj = "k";
  std::string score_precision = "f32";
};

// Registers --select, --layers, --score, --proj, --score-precision.
void add_router_options(CLI::App* cmd, RouterArgs& args);

// UsageError naming the flag for a --select that Selection::parse refuses; the check of k
// against the number of experts is Router::build's.
RouterOptions router_options_from(const RouterArgs& args);

// Base name of each expert's folder ("bank/experts/expert-03/" -> "expert-03"), input order.
std::vector<std::string> expert_names(const ExpertBank& bank);

}  // namespace pwmerge::cli
