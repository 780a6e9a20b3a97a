// pwmerge/recipe.h — a merge kept as a YAML file, and the grid of points it expands to.
//
//   base: bank/base                      # a folder or an offline Hub id; optional for adapter output
//   experts:                             # a path, or {name, path, weight}
//     - {name: pick-cup, path: runs/pick-cup, weight: 1.0}
//     - runs/open-drawer
//   experts_dir: bank/experts            # instead of experts: its subfolders, name order
//   interface: auto                      # auto | none | gr00t-n1.5 | a profile file
//   allow_interface_changes: false
//   calibration: bank/calib.safetensors  # ssr entries
//   contexts: bank/contexts.safetensors  # context-guided entries: {method: route, select: adaptive, episode: [0, 1]}
//   output: {dir: merged, format: checkpoint, dtype: base, out_rank: 8, threads: 0}
//   evaluate: {proxies: true, command: "python eval.py --checkpoint {output} --result {result}"}
//   merges:
//     - method: ties
//       lambda: [0.6, 0.8, 1.0]          # a list is a grid axis
//       density: [0.1, 0.2]
//       overrides:                     # per-module parameters, first full match wins
//         - {modules: 'action_head\..*', density: 0.5}
//     - {method: tsv, lambda: 0.3}
//
// Every static method of the registry (methods.h) and every parameter it takes may appear in a
// merge entry, under its library name (`common_fraction`, `sign_method`); so may the
// context-guided merge (`route`) with select, layers, score, proj, score_precision and the
// episode (required). Relative paths are relative to the recipe's folder.
//
// Grid. A list-valued parameter is an axis; an entry expands to the Cartesian product of its
// axes, the first axis in registry parameter order varying slowest. lambda is applied after the
// merge, so the points of one entry that differ only in lambda are one *unit*: one computation
// of the update, one output per value (as `static --lambda a,b` does).
//
// Names. A unit's folder is output.dir / NAME, NAME = the method, then "-<parameter>-<value>"
// for every parameter the entry sets other than lambda, in registry order (kebab-case names,
// numbers in shortest round-trip form), then "-lambda-<value>" when the entry sets a single
// lambda. An entry listing several lambdas writes NAME/lambda-<value>/ per value. Two units
// with one name are refused naming both lines.
//
// Shards. Units are numbered in recipe order (entries in file order, each entry's product in
// the order above) from 0; shard I of N (0 <= I < N) computes the units whose number is I mod N.
//
// Contract
//  * parse_recipe() refuses, as kConfig naming "FILE:LINE" and the key: YAML that does not
//    parse, an unknown or repeated key, a wrong type, a parameter the method does not take, a
//    value out of its range (the registry's message), an empty list, a route entry without an
//    episode. Values are parsed exactly (no locale, no YAML 1.1 "yes").
//  * Nothing is opened but the recipe itself: whether inputs exist and agree is the runner's
//    --plan (cli/cmd_run.cpp), which needs the bank.
#pragma once

#include <pwmerge/manifest.h>
#include <pwmerge/operators.h>
#include <pwmerge/router.h>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace pwmerge {

struct RecipeExpert {
  std::string name;  // "" = the adapter's own name (PeftAdapter::name())
  std::string path;  // absolute, or a Hub id
  std::optional<double> weight;
  int line = 0;
};

struct RecipeOutput {
  std::string dir;  // absolute
  OutputFormat format = OutputFormat::kCheckpoint;
  OutputDtype dtype = OutputDtype::kBase;
  std::optional<std::int64_t> out_rank;
  unsigned threads = 0;
};

// Per-module parameters of a merge entry: `overrides: [{modules: REGEX, density: 0.5}]`, the
// first override whose RE2 pattern fully matches a module's name wins (module_overrides.h).
// Override values are single values, not grid axes.
struct RecipeOverride {
  std::string modules;   // the pattern
  int line = 0;
  MergeOptions options;  // the unit's options with the override's parameters set
  Json parameters;       // {parameter: value} as given
};

// A context-guided unit (`method: context-guided`, alias `route`): the router's options and
// the episode of the recipe's `contexts` file whose decision is merged.
struct RecipeRoute {
  RouterOptions options;
  std::uint64_t episode = 0;
};

// One computation: a method with one value per parameter, and the lambdas it is written at.
struct RecipeUnit {
  std::size_t entry = 0;  // index into the recipe's merges
  int line = 0;           // of the entry
  std::string method;     // the registry's name
  std::optional<RecipeRoute> route;  // set for context-guided units; `options` then holds only the lambdas
  MergeOptions options;   // lambdas included; weights from the experts where the method takes them
  std::string name;       // folder name under output.dir
  bool lambda_subfolders = false;  // the entry lists several lambdas: NAME/lambda-<value>/
  std::vector<RecipeOverride> overrides;
  std::vector<std::string> folders() const;  // the output folders, relative to output.dir
};

// evaluate: {proxies: true, command: "python eval.py --checkpoint {output} --result {result}", timeout_s: 3600}
struct RecipeEvaluate {
  bool proxies = false;
  std::vector<std::string> command;  // argv, split as a POSIX shell splits words (quotes, backslashes); empty: none
  double timeout_s = 3600;
};

// Splits a command line into words the way a POSIX shell does for quotes and backslashes (no
// expansion of any kind: no variables, globs or pipes; the words are run without a shell).
// kConfig naming `source` for an unbalanced quote or an empty command.
std::vector<std::string> split_command(const std::string& text, const std::string& source);

struct Recipe {
  std::string source;  // the recipe file
  std::string base;    // absolute path, Hub id, or "" (none)
  std::vector<RecipeExpert> experts;
  std::string experts_dir;  // absolute, or ""
  std::string interface = "auto";
  bool allow_interface_changes = false;
  std::string calibration;  // absolute, or ""
  std::string contexts;     // absolute, or "": context-guided units
  RecipeOutput output;
  RecipeEvaluate evaluate;
  std::vector<RecipeUnit> units;  // the expanded grid, in unit order
};

// One output as a recipe: what pwmerge.json embeds as "recipe" (manifest.h), written by
// `static` and `run` alike, so a one-merge recipe and the same flags give the same bytes.
// to_json() is a recipe document without output.dir, every path relative to `folder` (the
// output's own folder), every parameter of the method given (defaults resolved), one lambda.
struct RecipePoint {
  std::string base;  // absolute folder, or "" (none)
  std::vector<std::pair<std::string, std::string>> experts;  // (name, absolute folder), bank order
  std::string interface = "auto";  // auto | none | gr00t-n1.5 | an absolute profile file
  bool allow_interface_changes = false;
  std::string calibration;  // absolute, or ""
  MergeOptions options;     // resolved, one lambda
  Json overrides = Json::array();  // [{"modules": PATTERN, parameter: value}], as the entry gave them
  OutputFormat format = OutputFormat::kCheckpoint;
  OutputDtype dtype = OutputDtype::kBase;
  std::optional<std::int64_t> out_rank;
  Json to_json(const std::string& folder) const;
};

// The recipe a manifest embeds, read as a recipe whose folder is `output_folder` (its one
// unit's name is unused: the output is that folder). kConfig naming the manifest when it
// records none or the point does not parse.
Recipe parse_recipe_point(const Json& point, const std::string& manifest_path, const std::string& output_folder);

// Reads and validates RECIPE (see above). With an experts list every unit's options are also
// checked against the bank size (MergeOptions::is_valid); with experts_dir the runner does it.
Recipe parse_recipe(const std::string& path);

// The same for a recipe given as a document rather than a file (the Python module's dict):
// relative paths are relative to `folder`; errors name `source` and the line of the document
// as printed with two-space indentation.
Recipe parse_recipe_document(const Json& document, const std::string& source, const std::string& folder);

// Whether unit `index` belongs to shard `shard` of `shards`.
inline bool in_shard(std::size_t index, std::size_t shard, std::size_t shards) { return index % shards == shard; }

// "2/5" -> {2, 5}; kUsage unless 0 <= I < N.
std::pair<std::size_t, std::size_t> parse_shard(const std::string& text);

}  // namespace pwmerge
