// The subcommands' work as functions of their options, each returning the report that
// `pwmerge CMD --json` prints. The command line (the add_* registrations, main.cpp) and the
// Python module (python/) are both thin layers over these, so a report from Python is the
// CLI's report, field for field.
//
// Contract
//  * Every function throws pwmerge::Error or cli::UsageError for bad input and writes nothing
//    then; an interrupt (pwmerge::request_cancel) stops a compile between modules, leaving
//    the destination as it was.
//  * Progress goes to stderr through log_line() (silenced by set_logging(false)); the
//    functions print nothing on stdout.
#pragma once

#include "merge_io.h"

#include <pwmerge/formats/json.h>

#include <functional>
#include <map>
#include <optional>
#include <string>

namespace pwmerge::cli {

// pwmerge static.
struct StaticArgs {
  std::string method = "wa";
  BankArgs bank;
  OutputArgs output;
  std::string lambda = "1.0";  // one value, a list "a,b", or a range "a:b:step"
  std::optional<std::string> space;
  std::string weights;
  std::string calib;
  // The methods' own parameters by registry name; unset = the method's default.
  std::map<std::string, std::optional<double>> numbers;
  std::map<std::string, std::optional<std::string>> choices;
  std::optional<std::uint64_t> seed;
};
Json static_command(const StaticArgs& args);
// The merge those options name (method, space, lambdas, parameters, weights), not yet checked
// against a bank (MergeOptions::is_valid does that). UsageError naming the flag.
MergeOptions merge_options_of(const StaticArgs& args);

// pwmerge inspect: a checkpoint, an adapter or run folder, a folder of experts or a
// .safetensors file.
Json inspect_command(const std::string& path, const std::string& interface = "auto", bool list_tensors = false);

// pwmerge methods --json.
Json methods_command();

// pwmerge verify: {"ok", "recomputed", "problems", "files_checked", ...}. A failed check is a
// report with ok = false, not an exception.
struct VerifyArgs {
  std::string base;
  std::string merged;
  std::string interface = "auto";
  bool recompute = false;
  BankArgs bank;  // --recompute: the experts
  std::string calib;
};
Json verify_command(const VerifyArgs& args);

// pwmerge run.
struct RunArgs {
  std::string recipe;  // a recipe file, or an output's pwmerge.json
  // Or the recipe as a document (the Python module's dict): paths relative to the working
  // folder. Having no file, it adds no recipe digest to the outputs' manifests (their recipe
  // points still record every merge exactly).
  std::optional<Json> document;
  bool plan = false;
  std::string shard = "0/1";
  bool force = false;
  std::optional<unsigned> threads;
  std::string hash_cache;
};
// `on_plan` sees the planned units before the first merge (the CLI prints them then). The
// report's "failed_outputs" counts the outputs whose evaluation hook failed.
Json run_command(const RunArgs& args, const std::function<void(const Json& units)>& on_plan = {});

}  // namespace pwmerge::cli
