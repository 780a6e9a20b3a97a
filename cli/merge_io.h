// What static, route and serve share: the base and expert options, opening them read-only,
// resolving and checking the frozen action interface, building the bank; and the options of
// a compiled output.
#pragma once

#include <pwmerge/bank.h>
#include <pwmerge/compiler.h>
#include <pwmerge/interface.h>
#include <pwmerge/operators.h>
#include <pwmerge/ssr.h>

#include <CLI/CLI.hpp>

#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace pwmerge::cli {

struct BankArgs {
  std::string base;
  std::vector<std::string> experts;
  std::string experts_dir;
  std::string interface = "auto";
  bool allow_interface_changes = false;
};

// Registers --base, --expert, --experts-dir, --interface, --allow-interface-changes.
void add_bank_options(CLI::App* cmd, BankArgs& args, const std::string& base_help);

struct BankInputs {
  std::optional<Checkpoint> base;
  InterfaceProfile profile;
  std::string interface_spec;  // as given: auto | none | gr00t-n1.5 | FILE
  std::string base_model;      // the base as a model card names it: its Hub id, or its folder's name
  bool interface_checks_disabled = false;
  std::unique_ptr<ExpertBank> bank;
  // --experts-dir: an output inside it would be taken for an expert by the next run.
  std::vector<std::string> listed_folders;
  const Checkpoint* base_ptr() const { return base ? &*base : nullptr; }
  // A compile request over these inputs (bank, base, interface, listed folders); the caller
  // adds the merge, the lambdas and any other input file.
  CompileRequest request() const;
};

// Opens everything and runs the interface checks before anything else can refuse an expert,
// so an expert that touches the action interface is reported as exactly that.
// `validate_count` sees the number of expert folders first (a usage error is cheaper then).
BankInputs open_bank_inputs(const BankArgs& args, const std::function<void(std::size_t)>& validate_count = {});

// SSR's calibration file, loaded on first use and shared by every ssr merge of one run.
class CalibrationInput {
 public:
  explicit CalibrationInput(std::string path) : path_(std::move(path)) {}
  const std::string& path() const { return path_; }
  const SsrStatistics& statistics(const ExpertBank& bank, unsigned threads);
  // What --plan checks without reducing raw inputs: the header against the bank (names,
  // widths) and, for a statistics file, its binding to the bank (loading it is cheap).
  void check(const ExpertBank& bank);
  Json record() const;  // the manifest's "calibration": file name, kind, sha256 (after check or statistics)

 private:
  std::string path_;
  std::optional<SsrStatistics> stats_;
  CalibrationKind kind_ = CalibrationKind::kRaw;
  std::string sha256_;
};

// The Merge `options` name over `in`; ssr reads `calibration` (UsageError when there is none).
// The Merge refers to `in` and to the calibration's statistics: both outlive it.
std::unique_ptr<Merge> make_merge(const BankInputs& in, const MergeOptions& options, CalibrationInput* calibration, unsigned threads);

// CompileRequest::recipe_point for a merge of `options` over `in` written with `output`: the
// one-merge recipe each output records (pwmerge/recipe.h), the same from static and from run.
// `overrides` as a recipe entry gives them ([{"modules": PATTERN, parameter: value}]).
std::function<Json(const std::string&, double)> recipe_point_of(const BankInputs& in, const MergeOptions& options, const CompileOptions& output,
                                                                const std::string& calibration, const Json& overrides = Json::array());

struct OutputArgs {
  std::string out;
  std::string format = "checkpoint";
  std::string dtype = "base";
  unsigned threads = 0;
  std::int64_t out_rank = 0;
  bool force = false;
  std::string hash_cache;
};

// Registers --out (required when `out_required`), --format, --dtype, --threads, --out-rank, --force,
// --hash-cache.
void add_output_options(CLI::App* cmd, OutputArgs& args, bool out_required);

// Validated compile options; refuses an existing destination before any expensive work
// (the compiler checks again). UsageError naming the flag.
CompileOptions compile_options_from(const OutputArgs& args, bool have_base);

}  // namespace pwmerge::cli
