// pwmerge run — every merge of a recipe (pwmerge/recipe.h), or the shard of them a job array
// assigns to this process; or, given an output's pwmerge.json, its recorded recipe point
// merged again and compared byte for byte.
//
// Before any merge: the recipe parses, the bank opens (every expert, the base, the shared
// interface, aligned shapes), every unit's options are valid for this bank, ssr units have a
// calibration file that fits it, and every destination is free or already complete. --plan
// stops there and prints the grid.
//
// A unit is complete when each of its folders holds a pwmerge.json recording the same merge
// (method, parameters, experts, lambda) whose listed output files are all present with their
// sizes and sha256: a re-submitted job array skips it. Without --force any other occupied
// destination is refused.
#include "commands.h"
#include "common.h"
#include "eval_hook.h"
#include "merge_io.h"
#include "router_args.h"
#include "report.h"

#include <pwmerge/compiler.h>
#include <pwmerge/error.h>
#include <pwmerge/formats/folder.h>
#include <pwmerge/formats/output.h>
#include <pwmerge/formats/sha256.h>
#include <pwmerge/manifest.h>
#include <pwmerge/methods.h>
#include <pwmerge/module_overrides.h>
#include <pwmerge/static_merge.h>
#include <pwmerge/proxies.h>
#include <pwmerge/recipe.h>
#include <pwmerge/router.h>
#include <pwmerge/ssr.h>
#include <pwmerge/verify.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>

namespace pwmerge::cli {
namespace {
namespace fs = std::filesystem;

BankArgs bank_args_of(const Recipe& recipe) {
  BankArgs args;
  args.base = recipe.base;
  for (const auto& e : recipe.experts) args.experts.push_back(e.name.empty() ? e.path : e.name + "=" + e.path);
  args.experts_dir = recipe.experts_dir;
  args.interface = recipe.interface;
  args.allow_interface_changes = recipe.allow_interface_changes;
  return args;
}

// Whether `folder` already holds this merge, complete and intact.
bool holds_merge(const fs::path& folder, const Json& merge_record) {
  std::error_code ec;
  if (!fs::exists(folder / kManifestName, ec)) return false;
  Manifest m;
  try {
    m = read_manifest(folder.string());
  } catch (const Error&) {
    return false;
  }
  if (InputJson(m.merge) != InputJson(merge_record)) return false;
  for (const auto& f : m.outputs) {
    const fs::path file = folder / f.path;
    if (!fs::is_regular_file(file, ec) || fs::file_size(file, ec) != f.bytes || sha256_file(file.string()) != f.sha256) return false;
  }
  return true;
}

struct PlannedUnit {
  const RecipeUnit* unit = nullptr;
  std::size_t index = 0;
  std::unique_ptr<Merge> merge;
  bool complete = false;
  std::uint64_t output_bytes = 0;  // per folder
  std::optional<RoutingDecision> decision;  // context-guided units
};

// The context file and the routers of a recipe's context-guided units, each built once.
class RoutingInputs {
 public:
  RoutingInputs(const ExpertBank& bank, const std::string& contexts) : bank_(bank), file_(ContextFile::open(contexts)), path_(contexts) {
    check_labels(file_, bank.size());
  }
  const ContextFile& file() const { return file_; }
  // The decision for one episode and the Merge of it, with route's provenance.
  std::pair<RoutingDecision, std::unique_ptr<Merge>> merge(const RecipeRoute& route, const std::string& where, unsigned threads) {
    std::string error;
    if (!route.options.is_valid(bank_.size(), &error)) throw_error(ErrorCategory::kConfig, where, error);
    if (route.episode >= file_.episodes())
      throw_error(ErrorCategory::kConfig, where, "episode " + std::to_string(route.episode) + ": " + path_ + " holds " + std::to_string(file_.episodes()) + " episodes");
    const std::string key = route.options.to_json().dump();
    auto it = routers_.find(key);
    if (it == routers_.end()) it = routers_.emplace(key, Router::build(bank_, route.options)).first;
    RoutingDecision decision = route_episodes(it->second, file_, {route.episode}, threads).front();
    if (!digest_) digest_ = sha256_file(path_);
    const Json provenance = {{"router", route.options.to_json()},
                             {"layers", it->second.layer_names()},
                             {"context", {{"file", path_}, {"sha256", *digest_}, {"episode", route.episode}}}};
    auto merge = make_routed_merge(bank_, decision, provenance);
    return {std::move(decision), std::move(merge)};
  }

 private:
  const ExpertBank& bank_;
  ContextFile file_;
  std::string path_;
  std::map<std::string, Router> routers_;
  std::optional<std::string> digest_;
};


// Bytes one output of a unit takes, near enough to plan disk space: a checkpoint is the base's
// tensors at the base's dtypes (--dtype aside); an adapter its factors in f32 (the configs and
// frozen files aside).
// `merge` null: an ssr unit under --plan, whose rank is the modules' total rank.
std::uint64_t output_bytes(const BankInputs& in, const Merge* merge, const Recipe& recipe) {
  std::uint64_t total = 0;
  if (recipe.output.format == OutputFormat::kAdapter) {
    for (const auto& m : in.bank->modules()) {
      auto rank = merge ? static_cast<std::uint64_t>(merge->rank(m)) : m.total_rank();
      if (recipe.output.out_rank) rank = std::min<std::uint64_t>(rank, static_cast<std::uint64_t>(*recipe.output.out_rank));
      total += rank * (m.rows + m.cols) * 4;
    }
    return total;
  }
  for (const auto& shard : in.base->shards())
    for (const auto& t : shard.tensors()) total += t.byte_size();
  return total;
}

std::string size_text(std::uint64_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f MB", static_cast<double>(bytes) / 1e6);
  return buf;
}

// `pwmerge run OUT/pwmerge.json`: the recipe point the manifest records, merged again into a
// scratch folder beside OUT and compared with OUT file by file (verify --recompute's check,
// with the inputs found from the recorded point instead of from flags).
// A unit's merge: its method over the bank, with its per-module overrides where it has some.
std::unique_ptr<Merge> make_unit_merge(const BankInputs& in, const RecipeUnit& unit, const std::string& source, CalibrationInput* calibration,
                                       unsigned threads) {
  std::unique_ptr<Merge> merge = make_merge(in, unit.options, calibration, threads);
  std::vector<ModuleOverride> overrides;
  for (const auto& o : unit.overrides)
    overrides.push_back({Pattern::compile(o.modules, source + ":" + std::to_string(o.line), "modules"), o.parameters,
                         make_static_merge(*in.bank, o.options, in.base_ptr())});
  return make_overridden_merge(std::move(merge), std::move(overrides));
}

Json overrides_json(const RecipeUnit& unit) {
  Json list = Json::array();
  for (const auto& o : unit.overrides) {
    Json entry = {{"modules", o.modules}};
    for (const auto& [key, value] : o.parameters.items()) entry[key] = value;
    list.push_back(std::move(entry));
  }
  return list;
}

// The method's scalar diagnostics (kept fractions, sign conflicts, ...) averaged over the
// modules that report them; lists (spectra) and the override index are left to the manifest.
Json mean_diagnostics(const std::vector<ModuleReport>& modules) {
  std::map<std::string, std::pair<double, std::size_t>> sums;
  for (const auto& m : modules)
    for (const auto& [key, value] : m.diagnostics.items())
      if (value.is_number() && key != "override") {
        auto& [sum, n] = sums[key];
        sum += value.get<double>();
        ++n;
      }
  Json out = Json::object();
  for (const auto& [key, sum_n] : sums) out[key] = sum_n.first / static_cast<double>(sum_n.second);
  return out;
}

// A results file appears complete or not at all (another shard may be gathering the report).
void write_result_file(const std::string& path, const Json& result) {
  fs::create_directories(fs::path(path).parent_path());
  replace_text_file(path, result.dump(2) + "\n");
}

Json rerun_manifest(const RunArgs& args) {
  if (args.plan || args.shard != "0/1" || args.force) throw UsageError("--plan, --shard and --force apply to recipes, not to a pwmerge.json");
  fs::path folder = fs::path(args.recipe).parent_path();
  if (folder.empty()) folder = ".";
  const Manifest manifest = read_manifest(folder.string());
  const Recipe recipe = parse_recipe_point(manifest.recipe, args.recipe, folder.string());
  BankInputs in = open_bank_inputs(bank_args_of(recipe));
  const RecipeUnit& unit = recipe.units.front();
  std::string error;
  if (!unit.options.is_valid(in.bank->size(), &error)) throw_error(ErrorCategory::kConfig, recipe.source, error);
  std::optional<CalibrationInput> calibration;
  if (!recipe.calibration.empty()) calibration.emplace(recipe.calibration);
  const unsigned threads = args.threads.value_or(0);
  const std::unique_ptr<Merge> merge = make_unit_merge(in, unit, recipe.source, calibration ? &*calibration : nullptr, threads);
  CompileRequest request = in.request();
  if (calibration) request.other_inputs.push_back(calibration->path());
  request.merge = merge.get();
  log_line("re-running the recipe point of " + folder.string() + " (" + unit.method + ", " + std::to_string(in.bank->size()) +
           " experts) to compare");
  VerifyReport report;
  recompute_output(request, folder.string(), manifest, &report);
  return {{"command", "run"}, {"recomputed", folder.string()}, {"problems", report.problems}};
}

}  // namespace

Json run_command(const RunArgs& args, const std::function<void(const Json& units)>& on_plan) {
  if (!args.document && fs::path(args.recipe).filename() == kManifestName) return rerun_manifest(args);
  Stopwatch clock;
  const auto [shard, shards] = parse_shard(args.shard);
  const Recipe recipe = args.document ? parse_recipe_document(*args.document, "recipe (a document)", fs::current_path().string())
                                      : parse_recipe(args.recipe);
  BankInputs in = open_bank_inputs(bank_args_of(recipe));
  const ExpertBank& bank = *in.bank;
  const unsigned threads = args.threads.value_or(recipe.output.threads);

  CompileOptions compile_template;
  compile_template.format = recipe.output.format;
  compile_template.dtype = recipe.output.dtype;
  compile_template.out_rank = recipe.output.out_rank;
  compile_template.threads = threads;
  compile_template.force = args.force;
  compile_template.out_dir = recipe.output.dir;
  compile_template.hash_cache = args.hash_cache;
  std::string error;
  if (!compile_template.is_valid(in.base.has_value(), &error)) throw_error(ErrorCategory::kConfig, recipe.source, "output: " + error);

  std::optional<CalibrationInput> calibration;
  if (!recipe.calibration.empty()) calibration.emplace(recipe.calibration);
  std::optional<RoutingInputs> routing;
  // Raw calibration inputs also give the proxies each expert's output error on its own inputs.
  std::optional<CalibrationFile> raw_inputs;
  if (recipe.evaluate.proxies && !recipe.calibration.empty()) {
    raw_inputs.emplace(CalibrationFile::open(recipe.calibration, calibration_schema(bank)));
    if (raw_inputs->kind() != CalibrationKind::kRaw) {
      log_line(recipe.calibration + " holds reduced statistics: the output-error proxy needs raw inputs and is left out");
      raw_inputs.reset();
    }
  }
  std::vector<PlannedUnit> plan;
  for (std::size_t i = 0; i < recipe.units.size(); ++i) {
    if (!in_shard(i, shard, shards)) continue;
    const RecipeUnit& unit = recipe.units[i];
    const std::string where = recipe.source + ":" + std::to_string(unit.line);
    PlannedUnit& p = plan.emplace_back();
    p.unit = &unit;
    p.index = i;
    if (unit.route) {
      if (recipe.contexts.empty()) throw_error(ErrorCategory::kConfig, where, "a route entry needs the episodes' contexts: contexts: FILE at the top of the recipe");
      if (!routing) routing.emplace(bank, recipe.contexts);
      auto [decision, merge] = routing->merge(*unit.route, where, threads);
      p.decision = std::move(decision);
      p.merge = std::move(merge);
    } else {
      if (!unit.options.is_valid(bank.size(), &error)) throw_error(ErrorCategory::kConfig, where, error);
      if (unit.options.method == MergeMethod::kSSR && !calibration)
        throw_error(ErrorCategory::kConfig, where, "an ssr merge needs calibration data: calibration: FILE at the top of the recipe");
      for (const auto& o : unit.overrides)
        if (!o.options.is_valid(bank.size(), &error)) throw_error(ErrorCategory::kConfig, recipe.source + ":" + std::to_string(o.line), error);
      // --plan reduces no raw calibration inputs: their header and digest stand for the merge.
      if (!args.plan || unit.options.method != MergeMethod::kSSR)
        p.merge = make_unit_merge(in, unit, recipe.source, calibration ? &*calibration : nullptr, threads);
      else
        calibration->check(bank);
    }
    p.output_bytes = output_bytes(in, p.merge.get(), recipe);
    p.complete = true;
    const Json merge_record = p.merge ? p.merge->record() : ssr_merge_record(bank, unit.options, calibration->record());
    const std::vector<std::string> folders = unit.folders();  // one per lambda
    for (std::size_t k = 0; k < folders.size(); ++k) {
      const fs::path destination = fs::path(recipe.output.dir) / folders[k];
      Json record = merge_record;
      record["lambda"] = unit.options.lambdas[k];
      const bool done = holds_merge(destination, record);
      p.complete = p.complete && done;
      std::error_code ec;
      if (!done && !args.force && fs::exists(fs::symlink_status(destination, ec)))
        throw_error(ErrorCategory::kUsage, destination.string(),
                    "exists and does not hold this merge complete; pass --force to replace it (" + where + ")");
    }
  }

  const std::size_t to_run = static_cast<std::size_t>(std::count_if(plan.begin(), plan.end(), [](const PlannedUnit& p) { return !p.complete; }));
  Json units = Json::array();
  for (const auto& p : plan) {
    units.push_back({{"unit", p.index}, {"name", p.unit->name}, {"line", p.unit->line}, {"method", p.unit->method},
                     {"folders", p.unit->folders()}, {"output_bytes", p.output_bytes}, {"complete", p.complete}});
  }
  if (on_plan) on_plan(units);
  if (args.plan) return {{"command", "run"}, {"plan", true}, {"shard", args.shard}, {"units", units}};
  log_line("recipe " + recipe.source + ": " + std::to_string(to_run) + " of " + std::to_string(plan.size()) + " units to merge (shard " + args.shard +
           ", " + std::to_string(recipe.units.size()) + " units in all)");
  if (to_run > 0) fs::create_directories(recipe.output.dir);
  const fs::path results = fs::path(recipe.output.dir) / kResultsFolder;
  std::size_t failed_points = 0;
  for (std::size_t u = 0; u < plan.size(); ++u) {
    PlannedUnit& p = plan[u];
    if (p.complete) continue;
    const ResourceUse before = clock.use();
    CompileRequest request = in.request();
    if (calibration) request.other_inputs.push_back(calibration->path());
    if (!recipe.contexts.empty()) request.other_inputs.push_back(recipe.contexts);
    if (!args.document) request.other_inputs.push_back(recipe.source);
    request.merge = p.merge.get();
    request.lambdas = p.unit->options.lambdas;
    CompileOptions options = compile_template;
    options.out_dir = (fs::path(recipe.output.dir) / p.unit->name).string();
    if (!p.unit->route) {  // a routed output records no recipe point: `pwmerge route` re-makes it
      const bool calibrated = method_info(p.unit->options.method).needs_calibration;  // as static, which takes --calib for ssr only
      request.recipe_point = recipe_point_of(in, p.unit->options, options, calibrated ? recipe.calibration : "", overrides_json(*p.unit));
    }
    std::optional<ProxyCollector> proxies;
    if (recipe.evaluate.proxies) {
      proxies.emplace(bank, raw_inputs ? &*raw_inputs : nullptr);
      request.observe_update = [&proxies](const BankModule& module, const ModuleUpdate& update) { proxies->add(module, update); };
    }
    options.force = true;  // checked above: the destination is free, or replacing it was asked for
    log_line("merging " + p.unit->name + " (" + p.unit->method + ", " + std::to_string(bank.size()) + " experts) into " +
             options.out_dir);
    CompileReport compiled;
    {
      ProgressBar bar(p.unit->name);
      compiled = compile(request, options, [&bar](std::size_t done, std::size_t total) {
        throw_if_interrupted();
        bar.update(done, total);
      });
    }
    const ResourceUse after = clock.use();
    Json result = {{"unit", p.index},
                   {"name", p.unit->name},
                   {"line", p.unit->line},
                   {"method", p.unit->method},
                   {"merge", p.merge->record()},
                   {"format", output_format_name(recipe.output.format)},
                   {"output_bytes", p.output_bytes},
                   {"diagnostics", mean_diagnostics(compiled.modules)},
                   // CPU is this unit's; peak RSS is the process's so far (the kernel keeps no per-unit peak)
                   {"timings", {{"wall_s", after.wall_s - before.wall_s}, {"cpu_s", after.cpu_s - before.cpu_s}, {"peak_rss_bytes", after.peak_rss_bytes}}}};
    if (p.decision) {
      const std::vector<std::string> names = expert_names(bank);
      Json route = {{"episode", p.unit->route->episode}, {"k", p.decision->k}, {"top1", names[p.decision->selected.front()]}};
      Json selected = Json::array();
      for (const std::size_t e : p.decision->selected) selected.push_back(names[e]);
      route["selected"] = selected;
      route["weights"] = p.decision->weights;
      if (routing->file().labels()) route["label"] = names[static_cast<std::size_t>((*routing->file().labels())[p.unit->route->episode])];
      result["route"] = std::move(route);
    }
    Json points = Json::array();
    const std::vector<std::string> folders = p.unit->folders();
    bool unit_ok = true;
    for (std::size_t k = 0; k < folders.size(); ++k) {
      const double lambda = p.unit->options.lambdas[k];
      Json point = {{"lambda", lambda}, {"folder", folders[k]}, {"status", "ok"}};
      if (proxies) point["proxies"] = proxies->to_json(lambda);
      if (!recipe.evaluate.command.empty()) {
        fs::create_directories(results);
        std::string stem = folders[k];
        std::replace(stem.begin(), stem.end(), '/', '_');
        const fs::path destination = fs::absolute(fs::path(recipe.output.dir) / folders[k]).lexically_normal();
        const HookOutcome hook = run_hook(recipe.evaluate.command, destination.string(), (results / (stem + ".hook.json")).string(),
                                          (results / (stem + ".hook.log")).string(), recipe.evaluate.timeout_s);
        point["hook"] = {{"exit_code", hook.exit_code}, {"seconds", hook.seconds}, {"log", stem + ".hook.log"}};
        point["scores"] = hook.scores;
        if (!hook.ok) {
          point["status"] = "failed";
          point["problem"] = hook.problem;
          unit_ok = false;
          ++failed_points;
          log_line(folders[k] + ": " + hook.problem);
        }
      }
      points.push_back(std::move(point));
    }
    result["status"] = unit_ok ? "ok" : "failed";
    result["points"] = std::move(points);
    write_result_file((results / (p.unit->name + ".json")).string(), result);
    units[u]["timings"] = result["timings"];
    units[u]["status"] = result["status"];
  }
  const std::size_t rows = write_report(recipe.output.dir);
  log_line("report of " + std::to_string(rows) + " outputs: " + (fs::path(recipe.output.dir) / "report.html").string());
  if (failed_points)
    log_line(std::to_string(failed_points) + " outputs failed their evaluation hook (see the report and " + results.string() + ")");
  return {{"command", "run"}, {"shard", args.shard}, {"units", units}, {"timings", clock.use().to_json()},
          {"ran", to_run}, {"failed_outputs", failed_points}};
}

namespace {

int run_recipe(const RunArgs& args, bool json) {
  const auto print_plan = [&](const Json& units) {
    if (json) return;
    for (const auto& u : units)
      std::printf("%s unit %zu %-40s %zu output%s of %s%s\n", args.plan ? "plan" : "run ", u["unit"].get<std::size_t>(),
                  u["name"].get<std::string>().c_str(), u["folders"].size(), u["folders"].size() == 1 ? "" : "s",
                  size_text(u["output_bytes"].get<std::uint64_t>()).c_str(), u["complete"].get<bool>() ? " (complete: skipped)" : "");
  };
  const Json out = run_command(args, print_plan);
  if (out.contains("recomputed")) {
    if (json) std::printf("%s\n", out.dump(2).c_str());
    for (const auto& p : out["problems"]) std::fprintf(stderr, "pwmerge: %s\n", p.get<std::string>().c_str());
    if (!out["problems"].empty()) return kExitVerifyFailed;
    if (!json) std::printf("recomputed %s from its recipe point: every file identical\n", out["recomputed"].get<std::string>().c_str());
    return kExitOk;
  }
  if (json) {
    std::printf("%s\n", out.dump(2).c_str());
  } else if (!args.plan) {
    const std::size_t ran = out["ran"].get<std::size_t>();
    std::printf("ran %zu units (%zu already complete) in %.2f s\n", ran, out["units"].size() - ran, out["timings"]["wall_s"].get<double>());
  }
  return out.value("failed_outputs", std::size_t{0}) > 0 ? kExitError : kExitOk;
}

}  // namespace

Command add_run(CLI::App& app) {
  auto* cmd = app.add_subcommand("run", "Run every merge of a YAML recipe (a grid when parameters are lists), or one shard of them");
  auto args = std::make_shared<RunArgs>();
  cmd->add_option("recipe", args->recipe, "The recipe (YAML), or an output's pwmerge.json to merge its recorded point again and compare")
      ->required();
  cmd->add_flag("--plan", args->plan, "Check everything that can be checked without merging, print the grid, write nothing");
  cmd->add_option("--shard", args->shard, "I/N: run only the units numbered I mod N (0 <= I < N), e.g. a job array's index and count")
      ->capture_default_str();
  cmd->add_flag("--force", args->force, "Replace destinations that exist but do not hold their merge complete");
  cmd->add_option("--threads", args->threads, "Worker threads (0 = all cores), over the recipe's output.threads");
  auto json = std::make_shared<bool>(false);
  cmd->add_flag("--json", *json, "Print a JSON summary on stdout");
  cmd->add_option("--hash-cache", args->hash_cache,
                  "Folder of input digests, as for static: the units after the first need not read the base again for its sha256");
  return {cmd, [args, json] { return run_recipe(*args, *json); }};
}

}  // namespace pwmerge::cli
